"""The bad-input corpus: scene files and command lines for every verb, tried as a new user would.

Each case runs ``hcm`` (``cosim.cli.main``, in this process: a case that crashed would raise here, which is the
traceback a user would see) in a working folder that holds files of the user's, and asserts
* the exit status (2 bad input, 3 numerical refusal, 4 an interface that cannot be opened),
* exactly one ``error:`` line on stderr, naming the key or the path (and, for a value, the value as written),
* no traceback,
* nothing written and nothing deleted: the whole working folder, byte for byte, is as it was.
"""

import os
import signal
from pathlib import Path

import pytest

from controller.outdir import claim
from cosim import cli

ROOT = Path(__file__).resolve().parents[1]
DEMO = (ROOT / "scenes" / "pneumatic_snap.toml").read_text()
TAPE = (ROOT / "scenes" / "pneumatic_pick_tape.toml").read_text()
CAN = (ROOT / "scenes" / "can_grasp_release.toml").read_text()
# the motor scene with the constant push of [motor] in place of its servo drive, whose checks these cases try
MOTOR = (ROOT / "scenes" / "motor_snap.toml").read_text().replace(
    "[drive]\non_s = 0.0", "[motor]\npush_over_snap_force = 1.5\non_s = 0.0")
USER_BYTES = b"my notes \xc3\xa9\n"


def edit(old, new, base=DEMO):
    assert old in base, old
    return base.replace(old, new, 1)


def top(line, base=DEMO):
    """``line`` added among the top-level keys."""
    return edit("duration_s = ", f"{line}\nduration_s = ", base)


def section(text, base=DEMO):
    """A table added at the end."""
    return base + "\n" + text + "\n"


def cut(old, base=DEMO):
    return edit(old, "", base)


# (id, scene file content, expected exit status, texts the error line must contain)
SCENES = [
    # --- the file itself
    ("binary", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", 2, ["bad.toml", "binary"]),
    ("latin1", "name = 'caf\xe9'\nduration_s = 0.1\n".encode("latin-1"), 2, ["bad.toml", "not UTF-8", "line 1"]),
    ("nul-in-text", b"duration_s = 0.1\n\x00\n", 2, ["bad.toml", "binary"]),
    ("deep-nesting", "x = " + "[" * 3000 + "]" * 3000 + "\n", 2, ["bad.toml", "nested too deeply"]),
    ("empty-file", "", 2, ["bad.toml", "duration_s", "is required"]),
    ("not-toml", "this is not a scene\n", 2, ["bad.toml", "not valid TOML"]),
    ("duplicate-key", top("duration_s = 0.2"), 2, ["not valid TOML"]),
    ("unterminated-string", top('name = "demo'), 2, ["not valid TOML"]),
    ("oversized", "duration_s = 0.1\n" + "#" * 1_100_000 + "\n", 2, ["bad.toml", "more than a scene file"]),
    # --- top-level keys
    ("typo-top", top("fingers = 'rom'"), 2, ["fingers", "did you mean 'finger'"]),
    ("unknown-top", top("colour = 'red'"), 2, ["colour", "unknown key"]),
    ("duration-string", edit("duration_s = 0.6", 'duration_s = "long"'), 2, ['duration_s = "long": must be']),
    ("duration-zero", edit("duration_s = 0.6", "duration_s = 0"), 2, ["duration_s = 0:", "> 0"]),
    ("duration-negative", edit("duration_s = 0.6", "duration_s = -1.5"), 2, ["duration_s = -1.5:"]),
    ("duration-huge", edit("duration_s = 0.6", "duration_s = 1e9"), 2, ["duration_s = 1e9:", "<= 3600"]),
    ("duration-nan", edit("duration_s = 0.6", "duration_s = nan"), 2, ["duration_s = nan:"]),
    ("duration-inf", edit("duration_s = 0.6", "duration_s = inf"), 2, ["duration_s = inf:"]),
    ("duration-bool", edit("duration_s = 0.6", "duration_s = true"), 2, ["duration_s = true:"]),
    ("duration-date", edit("duration_s = 0.6", "duration_s = 1979-05-27T07:32:00Z"), 2,
     ["duration_s = 1979-05-27T07:32:00Z:"]),
    ("duration-array", edit("duration_s = 0.6", "duration_s = [0.6]"), 2, ["duration_s = [0.6]:"]),
    ("duration-missing", cut("duration_s = 0.6"), 2, ["duration_s", "is required"]),
    ("name-empty", edit('name = "pneumatic_snap"', 'name = ""'), 2, ['name = "":', "must not be empty"]),
    ("name-blank", edit('name = "pneumatic_snap"', 'name = "   "'), 2, ['name = "   ":', "must not be empty"]),
    ("name-number", edit('name = "pneumatic_snap"', "name = 5"), 2, ["name = 5:", "a non-empty string"]),
    ("name-newline", edit('name = "pneumatic_snap"', r'name = "a\nb"'), 2, ["name = ", "one line"]),
    ("description-number", edit(DEMO.split("description = ")[1].split("\n")[0], "5"), 2, ["description = 5:"]),
    ("plant-typo", edit('plant = "direct"', 'plant = "fmuu"'), 2, ['plant = "fmuu":', "did you mean 'fmu'"]),
    ("finger-typo", edit('finger = "rom"', 'finger = "romm"'), 2, ['finger = "romm":', "'rom'"]),
    ("record-string", top('record = "finger_open"'), 2, ['record = "finger_open":', "an array"]),
    ("record-empty-name", top('record = [""]'), 2, ['record = [""]:']),
    ("record-unknown", top('record = ["finger_opne"]'), 2, ["record", "did you mean 'finger_open'"]),
    # --- sections
    ("section-not-table", top("supply = 5", cut("[supply]\npressure_kPa = 150.0")), 2,
     ["supply = 5:", "must be a table"]),
    ("section-array-of-tables", edit("[supply]", "[[supply]]"), 2, ["supply", "must be a table"]),
    ("supply-negative", edit("pressure_kPa = 150.0", "pressure_kPa = -20"), 2,
     ["[supply].pressure_kPa = -20:", ">= 0"]),
    ("supply-huge", edit("pressure_kPa = 150.0", "pressure_kPa = 1e6"), 2, ["[supply].pressure_kPa = 1e6:"]),
    ("supply-temperature", edit("[supply]", "[supply]\ntemperature_K = 0"), 2, ["[supply].temperature_K = 0:"]),
    ("supply-typo", edit("[supply]", "[supply]\npresure_kPa = 100"), 2, ["presure_kPa", "did you mean"]),
    ("atmosphere-low", section("[atmosphere]\npressure_kPa = 10"), 2, ["[atmosphere].pressure_kPa = 10:"]),
    ("chamber-dead-volume", section("[chamber]\ndead_volume_cm3 = 0"), 2, ["[chamber].dead_volume_cm3 = 0:"]),
    ("chamber-units-float", section("[chamber]\nunits = 1.5"), 2, ["[chamber].units = 1.5:", "an integer"]),
    ("chamber-units-many", section("[chamber]\nunits = 3"), 2, ["[chamber].units = 3:", "<= 2"]),
    ("chamber-unknown", section("[chamber]\nvolume_cm3 = 3"), 2, ["volume_cm3", "unknown key"]),
    ("release-polytropic", section("[release_chamber]\npolytropic_exponent = 2"), 2,
     ["[release_chamber].polytropic_exponent = 2:"]),
    ("ribbon-preset", edit('preset = "pneumatic"', 'preset = "spring"'), 2, ['[ribbon].preset = "spring":']),
    ("ribbon-thickness", edit("[ribbon]", "[ribbon]\nthickness_mm = 0"), 2, ["[ribbon].thickness_mm = 0:"]),
    ("ribbon-prestress", edit("[ribbon]", "[ribbon]\nprestress_mm = 1000"), 2,
     ["[ribbon].prestress_mm = 1000:", "below the ribbon's length"]),
    ("ribbon-tilt", edit("[ribbon]", "[ribbon]\ntilt_deg = 90"), 2, ["[ribbon].tilt_deg = 90:", "<= 45"]),
    ("ribbon-ends", edit("[ribbon]", '[ribbon]\nends = "free"'), 2, ['[ribbon].ends = "free":']),
    # in range (the bound is open at 0) but with buckling loads that underflow to 0: a ZeroDivisionError before
    ("ribbon-modulus-underflow", edit("[ribbon]", "[ribbon]\nyoungs_modulus_MPa = 5e-324"), 2,
     ["ribbon.E = 4.94e-318 Pa", "too small to compute with"]),
    ("ribbon-rigidity-underflow", edit("[ribbon]", "[ribbon]\nrigidity_factor = 5e-324"), 2,
     ["ribbon.rigidity_factor = 4.94e-324", "too small to compute with"]),
    ("pads-friction", section("[pads]\nfriction = -1"), 2, ["[pads].friction = -1:"]),
    ("valve-critical", section("[valves.inlet]\ncritical_ratio = 0.95"), 2,
     ["[valves.inlet].critical_ratio = 0.95:", "<= 0.9"]),
    ("valve-laminar-below-critical", section("[valves.inlet]\ncritical_ratio = 0.9\nlaminar_ratio = 0.9"), 2,
     ["[valves.inlet].laminar_ratio = 0.9:", "must exceed critical_ratio"]),
    ("valve-unknown", section("[valves.outlet]\ndead_time_ms = 1"), 2, ["[valves].outlet", "unknown key"]),
    ("valves-not-table", section("valves = 5", DEMO.split("[supply]")[0]) + DEMO[DEMO.index("[supply]"):], 2,
     ["valves"]),
    ("valve-drive", section('[valves.inlet]\ndrive = "magic"'), 2, ['[valves.inlet].drive = "magic":']),
    ("valve-pwm", section("[valves.inlet]\npwm_frequency_Hz = 0"), 2, ["[valves.inlet].pwm_frequency_Hz = 0:"]),
    ("method-unknown", edit('method = "esdirk3"', 'method = "euler"'), 2, ['[numerics].method = "euler":']),
    ("step-zero", edit("[numerics]", "[numerics]\nstep_ms = 0"), 2, ["[numerics].step_ms = 0:", "> 0"]),
    ("step-over-macro", edit('method = "esdirk3"', 'method = "sdirk2"\nstep_ms = 0.75'), 2,
     ["[numerics].step_ms = 0.75:", "must not exceed macro_step_ms"]),
    ("step-count", edit("[numerics]", "[numerics]\nstep_ms = 1e-9"), 2,
     ["[numerics].step_ms = 1e-9:", "plant steps"]),
    ("macro-longer-than-scene", edit("macro_step_ms = 0.5", "macro_step_ms = 700"),
     2, ["[numerics].macro_step_ms = 700:", "must not exceed the scene's duration (duration_s = 0.6)"]),
    ("macro-not-dividing", edit("macro_step_ms = 0.5", "macro_step_ms = 0.7"), 2,
     ["[numerics].macro_step_ms = 0.7:", "whole steps"]),
    ("error-estimate-string", edit("[numerics]", '[numerics]\nerror_estimate = "yes"'), 2,
     ['[numerics].error_estimate = "yes":', "true or false"]),
    ("rtol-zero", edit("rtol = 1e-6", "rtol = 0"), 2, ["[numerics].rtol = 0:"]),
    ("on-unstable", edit("[numerics]", '[numerics]\non_unstable = "ignore"'), 2, ['on_unstable = "ignore":']),
    ("rk4-unstable-refused", edit('method = "esdirk3"', 'method = "rk4"\nstep_ms = 0.25\non_unstable = "refuse"'), 3,
     ["largest stable step"]),
    # --- commands
    ("commands-not-array", top("commands = 5", DEMO.split("[[commands]]")[0]), 2, ["commands", "array"]),
    ("command-no-time", edit("t_s = 0.1\n", ""), 2, ["[[commands]] #1", "needs t_s"]),
    ("command-after-end", edit("t_s = 0.4", "t_s = 0.9"), 2, ["[[commands]] #3.t_s = 0.9:", "after the scene's end"]),
    ("command-out-of-order", edit("t_s = 0.3", "t_s = 0.05"), 2, ["[[commands]] #2.t_s = 0.05:", "precede"]),
    ("command-no-input", section("[[commands]]\nt_s = 0.5"), 2, ["[[commands]] #4", "sets no input"]),
    ("command-unknown-input", edit("inlet_valve_cmd = 1.0", "inlet_valve = 1.0"), 2,
     ["inlet_valve", "did you mean 'inlet_valve_cmd'"]),
    ("command-value", edit("inlet_valve_cmd = 1.0", "inlet_valve_cmd = 2"), 2,
     ["[[commands]] #1.inlet_valve_cmd = 2:", "<= 1"]),
    ("command-negative-time", edit("t_s = 0.1", "t_s = -1"), 2, ["[[commands]] #1.t_s = -1:"]),
    # --- pymunk fingers, payloads, lifts
    ("chain-with-rom", section("[chain]\nsegments = 16"), 2, ["chain", "pymunk"]),
    ("lift-with-rom", section("[lift]\nt_start_s = 0.1"), 2, ["lift", "pymunk"]),
    ("payload-kind-with-rom", section('[payload]\nkind = "box"\nmass_g = 10\ndiameter_mm = 20'), 2,
     ["payload.kind", "pymunk"]),
    ("rom-payload-without-diameter", section("[payload]\nmass_g = 10"), 2, ["[payload].diameter_mm", "required"]),
    ("chain-segments-few", edit("segments = 16", "segments = 2", MOTOR), 2, ["[chain].segments = 2:"]),
    ("chain-segments-many", edit("segments = 16", "segments = 100000", MOTOR), 2,
     ["[chain].segments = 100000:", "<= 512"]),
    ("lift-after-end", edit("t_start_s = 0.45", "t_start_s = 5.0", TAPE), 2,
     ["[lift].t_start_s = 5.0:", "not before the scene's end (duration_s = 2.9)"]),
    ("lift-speed-zero", edit("speed_mm_per_s = 50.0", "speed_mm_per_s = 0", TAPE), 2,
     ["[lift].speed_mm_per_s = 0:"]),
    ("payload-without-mass", cut("mass_g = 44.0\n", TAPE), 2, ["[payload].mass_g", "required"]),
    ("payload-mass-huge", edit("mass_g = 44.0", "mass_g = 1e9", TAPE), 2, ["[payload].mass_g = 1e9:"]),
    ("payload-kind", edit('kind = "tape_roll"', 'kind = "roll"', TAPE), 2, ['[payload].kind = "roll":']),
    ("fmu-with-payload", edit('plant = "direct"', 'plant = "fmu"', TAPE), 2, ["[payload]", "plant = 'fmu'"]),
    # --- the motor
    ("motor-both-pushes", edit("push_over_snap_force = 1.5", "push_over_snap_force = 1.5\npush_N = 1", MOTOR), 2,
     ["[motor]", "exactly one"]),
    ("motor-no-push", edit("push_over_snap_force = 1.5\n", "", MOTOR), 2, ["[motor]", "exactly one"]),
    ("motor-off-before-on", edit("on_s = 0.0", "on_s = 0.1\noff_s = 0.05", MOTOR), 2,
     ["[motor].off_s = 0.05:", "after on_s (0.1)"]),
    ("motor-on-after-end", edit("on_s = 0.0", "on_s = 1.0", MOTOR), 2, ["[motor].on_s = 1.0:", "never push"]),
    # --- CAN scenes
    ("bench-without-can", section("[bench]\ngrasp_at_s = [0.1]"), 2, ["[bench]", "needs a [can] table"]),
    ("can-with-commands", section("[[commands]]\nt_s = 0.2\ninlet_valve_cmd = 1.0", CAN), 2,
     ["[[commands]]", "firmware"]),
    ("bench-after-end", edit("release_at_s = [3.0]", "release_at_s = [9.0]", CAN), 2,
     ["[bench].release_at_s = [9.0]:", "9 s is after the scene's end (duration_s = 3.6)"]),
    ("bench-negative-time", edit("grasp_at_s = [0.1]", "grasp_at_s = [-1]", CAN), 2,
     ["[bench].grasp_at_s = [-1]:", "each >= 0"]),
    ("bench-time-string", edit("grasp_at_s = [0.1]", 'grasp_at_s = "0.1"', CAN), 2, ['[bench].grasp_at_s = "0.1":']),
    ("can-bitrate", edit("bitrate = 500000", "bitrate = 5", CAN), 2, ["[can].bitrate = 5:", ">= 10000"]),
    ("can-log-suffix", edit('log = "can.asc"', 'log = "can.txt"', CAN), 2, ['[can].log = "can.txt":']),
    ("can-drop", edit("[can]", "[can]\ndrop_probability = 2", CAN), 2, ["[can].drop_probability = 2:"]),
]


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A user's working folder, made current: a file and a folder of theirs, scenes, earlier results, a link."""
    work = tmp_path / "work"
    (work / "mine").mkdir(parents=True)
    (work / "notes.txt").write_bytes(USER_BYTES)
    (work / "mine" / "data.csv").write_text("1,2\n")
    (work / "scenes").mkdir()
    for name in ("pneumatic_snap", "pneumatic_pick_tape", "motor_snap"):
        (work / "scenes" / f"{name}.toml").write_text((ROOT / "scenes" / f"{name}.toml").read_text())
    for folder, verb in (("run_result", "hcm run"), ("capacity_result", "hcm capacity"), ("edited", "hcm run")):
        with claim(work / folder, verb).writing() as out:
            (out / "summary.json").write_text("{}\n")
    (work / "edited" / "summary.json").write_text('{"my": "edit"}\n')
    os.symlink(work / "mine", work / "link")
    (work / "home").mkdir()
    monkeypatch.chdir(work)
    from plant_models.jit import cache_root
    monkeypatch.setenv("HCM_CACHE_DIR", cache_root())      # the compiled kernels' cache stays where it was
    monkeypatch.setenv("HOME", str(work / "home"))       # no ~/can.conf of the user; the home folder case
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mpl"))   # matplotlib's font cache: not the user's files
    for key in [k for k in os.environ if k.startswith("CAN_")]:
        monkeypatch.delenv(key)
    handler = signal.getsignal(signal.SIGTERM)
    yield work
    signal.signal(signal.SIGTERM, handler)


def tree(root):
    out = {}
    for path in sorted(Path(root).rglob("*")):
        rel = path.relative_to(root).as_posix()
        out[rel] = (f"link -> {os.readlink(path)}" if path.is_symlink() else
                    "dir" if path.is_dir() else path.read_bytes())
    return out


def refused(work, capsys, argv, status, expect):
    """Run ``hcm argv`` and check the refusal contract; return the error line."""
    before = tree(work)
    capsys.readouterr()
    try:
        rc = cli.main(list(argv))
    except SystemExit as exc:        # argparse's own exit
        rc = exc.code
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert rc == status, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for text in expect:
        assert text in lines[0], lines[0]
    assert tree(work) == before, "the working folder changed"
    assert (work / "notes.txt").read_bytes() == USER_BYTES
    return lines[0]


@pytest.mark.parametrize("content, status, expect", [c[1:] for c in SCENES], ids=[c[0] for c in SCENES])
def test_bad_scene_is_refused_with_one_line(work, capsys, content, status, expect):
    scene = work / "bad.toml"
    scene.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    refused(work, capsys, ["run", "bad.toml", "--out", "out/bad"], status, expect)


SNAP = "scenes/pneumatic_snap.toml"
TAPE_SCENE = "scenes/pneumatic_pick_tape.toml"
OUT_REFUSALS = [
    (".", "is the current folder"), ("", 'is empty'), ("/", "filesystem root"), ("..", "holds the current folder"),
    ("notes.txt", "is a file"), ("mine", "did not write (data.csv)"), ("scenes", "holds "),
    ("/dev/null", "not a folder"), ("/dev/null/out", "/dev/null is not a folder"), ("link", "symbolic link"),
    ("notes.txt/out", "notes.txt is not a folder"), ("edited", "summary.json was changed"),
]
HOME = "HOME"      # replaced by the home folder's path


def _out(path, work):
    return str(work / "home") if path == HOME else path


COMMANDS = [
    *[(["run", SNAP, "--out", p], 2, [f"--out {p}" if p else '--out ""', why]) for p, why in OUT_REFUSALS],
    (["run", SNAP, "--out", "capacity_result"], 2, ["earlier result of hcm capacity, not of hcm run"]),
    (["run", SNAP, "--out", HOME], 2, ["is your home folder"]),
    (["run", "scenes", "--out", "o"], 2, ["scenes: is a folder, not a scene file"]),
    (["run", "missing.toml", "--out", "o"], 2, ["missing.toml: no such scene file"]),
    (["run", "/dev/zero", "--out", "o"], 2, ["/dev/zero: is not a regular file"]),
    (["run", "", "--out", "o"], 2, ['SCENE "": is empty']),
    (["run", SNAP], 2, ["hcm run", "--out"]),
    (["run", "--out", "o"], 2, ["hcm run", "SCENE"]),
    (["run", SNAP, "--out", "o", "--colour"], 2, ["unrecognized arguments: --colour"]),
    (["runn", SNAP], 2, ["invalid choice: 'runn'"]),
    ([], 2, ["COMMAND"]),
    # capacity
    *[(["capacity", TAPE_SCENE, "--out", p], 2, [f"--out {p}", why]) for p, why in OUT_REFUSALS[:6]],
    (["capacity", TAPE_SCENE, "--out", "run_result"], 2, ["earlier result of hcm run, not of hcm capacity"]),
    (["capacity", SNAP, "--out", "o"], 2, ["pneumatic_snap.toml", "mass_g"]),
    (["capacity", TAPE_SCENE, "--out", "o", "--min-g", "-1"], 2, ["--min-g -1:"]),
    (["capacity", TAPE_SCENE, "--out", "o", "--max-g", "inf"], 2, ["--max-g inf:"]),
    (["capacity", TAPE_SCENE, "--out", "o", "--max-g", "10"], 2, ["--max-g 10:", "above --min-g (44.0 g)"]),
    (["capacity", TAPE_SCENE, "--out", "o", "--tol", "0"], 2, ["--tol 0:"]),
    (["capacity", TAPE_SCENE, "--out", "o", "--tol", "inf"], 2, ["--tol inf:"]),
    (["capacity", TAPE_SCENE, "--out", "o", "--tol", "nan"], 2, ["--tol nan:"]),
    (["capacity", TAPE_SCENE, "--out", "o", "--min-g", "abc"], 2, ["--min-g", "'abc'"]),
    # fmu build
    *[(["fmu", "build", "--out", p], 2, [f"--out {p}" if p else '--out ""', why]) for p, why in OUT_REFUSALS[:9]],
    (["fmu", "build", "--out", "run_result"], 2, ["earlier result of hcm run, not of hcm fmu build"]),
    (["fmu", "build", "--finger", "beam"], 2, ["--finger", "'beam'"]),
    (["fmu"], 2, ["hcm fmu", "VERB"]),
    # bench: log folders and files
    *[(["bench", "--interface", "hcmsim", "--log-dir", p, "grasp"], 2, [f"--log-dir {p}" if p else '--log-dir ""',
                                                                         why]) for p, why in OUT_REFUSALS[:9]],
    (["bench", "--interface", "hcmsim", "--log-dir", "run_result", "grasp"], 2, ["earlier result of hcm run"]),
    (["bench", "--interface", "hcmsim", "--can-log", "../x.asc", "grasp"], 2, ["--can-log ../x.asc:", "plain"]),
    (["bench", "--interface", "hcmsim", "--can-log", "sub/x.asc", "grasp"], 2, ["--can-log sub/x.asc:"]),
    (["bench", "--interface", "hcmsim", "--can-log", "/tmp/x.asc", "grasp"], 2, ["--can-log /tmp/x.asc:"]),
    (["bench", "--interface", "hcmsim", "--can-log", "x.txt", "grasp"], 2, ["--can-log x.txt:", ".asc"]),
    (["bench", "--interface", "hcmsim", "--can-log", "telemetry.csv", "grasp"], 2, ["--can-log telemetry.csv:"]),
    (["bench", "--interface", "hcmsim", "--can-log", "", "grasp"], 2, ['--can-log "":']),
    # bench: configuration
    (["bench", "--can-config", "missing.conf", "status"], 2, ["--can-config missing.conf: no such file"]),
    (["bench", "--can-config", "notes.txt", "status"], 2, ["--can-config notes.txt:", "INI"]),
    (["bench", "--can-config", "mine", "status"], 2, ["--can-config mine: is not a file"]),
    (["bench", "--interface", "hcmsim", "--can-context", "lab", "status"], 2, ["--can-context lab:", "[lab]"]),
    (["bench", "status"], 2, ["interface: none configured"]),
    (["bench", "--interface", "nosuch", "status"], 2, ["'nosuch' is not a python-can interface"]),
    (["bench", "--interface", "hcmsim", "--bitrate", "5", "status"], 2, ["bitrate: 5 bit/s"]),
    (["bench", "--interface", "hcmsim", "--bitrate", "fast", "status"], 2, ["--bitrate", "'fast'"]),
    (["bench", "--interface", "hcmsim", "--channel", "", "status"], 2, ['--channel "":']),
    (["bench", "--interface", "socketcan", "--channel", "vcan0", "status"], 4,
     ["cannot open CAN interface 'socketcan' channel 'vcan0'"]),
    # bench: command values
    (["bench", "--interface", "hcmsim", "--timeout", "-1", "grasp"], 2, ["--timeout -1:"]),
    (["bench", "--interface", "hcmsim", "--timeout", "0", "grasp"], 2, ["--timeout 0:"]),
    (["bench", "--interface", "hcmsim", "--timeout", "nan", "grasp"], 2, ["--timeout nan:"]),
    (["bench", "--interface", "hcmsim", "--target-pressure", "300", "grasp"], 2, ["closing_target: 300 kPa"]),
    (["bench", "--interface", "hcmsim", "--target-pressure", "nan", "grasp"], 2, ["closing_target: nan kPa"]),
    (["bench", "--interface", "hcmsim", "cycle", "0", "1"], 2, ["cycle N: 0"]),
    (["bench", "--interface", "hcmsim", "cycle", "3", "40"], 2, ["cycle F: 40 Hz"]),
    (["bench", "--interface", "hcmsim", "cycle", "3", "nan"], 2, ["cycle F: nan Hz"]),
    (["bench", "--interface", "hcmsim", "cycle", "x", "1"], 2, ["argument N", "'x'"]),
    (["bench", "--interface", "hcmsim", "cycle", "3"], 2, ["F"]),
    (["bench", "--interface", "hcmsim", "open"], 2, ["invalid choice: 'open'"]),
    # tune
    (["tune", "--target-kPa", "-5"], 2, ["--target-kPa -5:"]),
    (["tune", "--target-kPa", "nan"], 2, ["--target-kPa nan:"]),
    (["tune", "--target-kPa", "500"], 2, ["--target-kPa 500:", "below the supply"]),
    (["tune", "--phase-margin-deg", "500"], 2, ["--phase-margin-deg 500:"]),
    (["tune", "--scene", "missing.toml"], 2, ["missing.toml: no such scene file"]),
    (["tune", "--scene", "mine"], 2, ["mine: is a folder"]),
    (["tune", "--scene", "notes.txt"], 2, ["notes.txt: not valid TOML"]),
    (["tune", "--scene", "scenes/motor_snap.toml"], 2, ["--scene scenes/motor_snap.toml: has no closing chamber"]),
    (["tune", "--write", "notes.txt"], 2, ["--write notes.txt:", "not a firmware config"]),
    (["tune", "--write", "mine"], 2, ["--write mine:", "must name a file"]),
    (["tune", "--write", ""], 2, ['--write "":']),
    (["tune", "--write", "/dev/null/x"], 2, ["--write /dev/null/x:"]),
    (["tune", "--target-kPa", "140", "--verify", "--out", "t"], 2,
     ["--target-kPa 140:", "between 130 and 150 kPa", "below 150 kPa (the supply)"]),
    (["tune", "--target-kPa", "35", "--verify", "--out", "t"], 2, ["--target-kPa 35:", "target_min (30 kPa)"]),
]


@pytest.mark.parametrize("argv, status, expect", COMMANDS, ids=[" ".join(c[0]) or "(none)" for c in COMMANDS])
def test_bad_command_line_is_refused_with_one_line(work, capsys, argv, status, expect):
    refused(work, capsys, [_out(a, work) for a in argv], status, expect)


def test_the_corpus_is_large_enough():
    """The issue's floor: at least 120 cases, scene files and command lines of every verb."""
    verbs = {c[0][0] for c in COMMANDS if c[0]}
    assert len(SCENES) + len(COMMANDS) >= 120
    assert {"run", "capacity", "fmu", "bench", "tune"} <= verbs
