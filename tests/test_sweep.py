"""hcm sweep: parameters and plans, scene overrides, a LocalCluster sweep with a failing sample, resuming after an
interruption, and a cluster of `dask scheduler` / `dask worker` processes on 127.0.0.1."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim import sweep
from cosim.errors import ConfigError, SceneError
from cosim.scene import load_scene
from cosim.sweep_journal import journal_path
from numerics_helpers import ROOT, short_snap_scene

SNAP = ROOT / "scenes" / "pneumatic_snap.toml"


def _hcm(*args, timeout=600, **kw):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, **kw)


# ---- scene overrides ---------------------------------------------------------------------------------------------
def test_overrides_set_the_scene_keys_in_their_units():
    s = load_scene(SNAP, {"supply.pressure_kPa": 120.0, "valves.inlet.dead_time_ms": 2.0,
                          "chamber.dead_volume_cm3": 3.0, "numerics.macro_step_ms": 1.0})
    assert s.params.env.supply_pressure == pytest.approx(s.params.env.atmosphere_pressure + 120e3)
    assert s.params.inlet.dead_time == pytest.approx(2e-3) and s.params.exhaust.dead_time == pytest.approx(1e-3)
    assert s.params.close_chamber.dead_volume == pytest.approx(3e-6) and s.macro_step == pytest.approx(1e-3)


@pytest.mark.parametrize("overrides, words", [
    ({"supply.presure_kPa": 1.0}, "did you mean 'supply.pressure_kPa'"),
    ({"valves.inlt.dead_time_ms": 1.0}, "did you mean 'valves.inlet.dead_time_ms'"),
    ({"supply.pressure_kPa": 5000.0}, "[supply].pressure_kPa = 5000.0 (override): out of range"),
    ({"numerics.macro_step_ms": 0.7}, "(override): must divide duration_s"),
])
def test_bad_overrides_name_the_key_and_value(overrides, words):
    with pytest.raises(SceneError) as exc:
        load_scene(SNAP, overrides)
    assert words in str(exc.value)


# ---- parameters and plans ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, words", [
    ("supply.pressure_kPa", "must be KEY=LO:HI:N"),
    ("supply.presure_kPa=1:2:3", "did you mean 'supply.pressure_kPa'"),
    ("supply.pressure_kPa=1:2", "must be supply.pressure_kPa=LO:HI:N"),
    ("supply.pressure_kPa=1:2:0", "N = 0 must be a whole number"),
    ("supply.pressure_kPa=a:2:3", "not a number"),
    ("supply.pressure_kPa=normal:1:0", "SD > 0"),
    ("ribbon.preset=1:2:3", "is not a number"),
])
def test_bad_params_are_refused_naming_them(text, words):
    with pytest.raises(ConfigError) as exc:
        sweep.parse_param(text)
    assert str(exc.value).startswith("--param") and words in str(exc.value)


def test_grid_order_and_integer_keys():
    plan = sweep.make_plan([sweep.parse_param("supply.pressure_kPa=60:200:3"),
                            sweep.parse_param("chain.segments=8:16:2")])
    assert plan.samples == 6
    assert [plan.values(i) for i in (0, 1, 5)] == [
        {"supply.pressure_kPa": 60.0, "chain.segments": 8}, {"supply.pressure_kPa": 60.0, "chain.segments": 16},
        {"supply.pressure_kPa": 200.0, "chain.segments": 16}]
    with pytest.raises(ConfigError, match="cannot be mixed"):
        sweep.make_plan([sweep.parse_param("supply.pressure_kPa=60:200:3"),
                         sweep.parse_param("chamber.dead_volume_cm3=uniform:3:7")], samples=4)


def test_monte_carlo_draws_are_per_sample_and_distributed_as_asked():
    """Sample i's draws depend on (seed, i) only: the same in any order; a new seed changes them. 4000 draws: the
    sample mean within 5 standard errors of the distribution's (a false alarm once in ~2 million runs), the uniform
    draws inside their range, the normal's standard deviation within 5 % (its standard error is 1.1 %)."""
    params = [sweep.parse_param("chamber.dead_volume_cm3=normal:5:1.5"),
              sweep.parse_param("supply.pressure_kPa=uniform:60:200")]
    plan = sweep.make_plan(params, samples=4000, seed=7)
    forward = [plan.values(i) for i in range(plan.samples)]
    assert [plan.values(i) for i in reversed(range(plan.samples))][::-1] == forward
    assert sweep.make_plan(params, samples=4000, seed=8).values(0) != forward[0]
    v = np.array([s["chamber.dead_volume_cm3"] for s in forward])
    p = np.array([s["supply.pressure_kPa"] for s in forward])
    n = len(v)
    assert abs(v.mean() - 5.0) < 5 * 1.5 / np.sqrt(n) and abs(v.std() / 1.5 - 1) < 0.05
    assert p.min() >= 60 and p.max() <= 200 and abs(p.mean() - 130.0) < 5 * (140 / np.sqrt(12)) / np.sqrt(n)
    assert len({plan.sample_seed(i) for i in range(n)}) == n


# ---- running -------------------------------------------------------------------------------------------------------
def _rows(out):
    return list(csv.DictReader(open(out / "results.csv")))


def test_local_cluster_sweep_records_a_failed_sample_and_goes_on(tmp_path):
    """rk4 at 0.5 ms is beyond its stability limit (0.21 ms): that sample fails with the message, the 0.1 ms one runs.
    The supply grid: 40 kPa is below the model's static snap pressure (63 kPa), so it does not snap; 150 kPa does."""
    scene = short_snap_scene(tmp_path, extra="")
    text = scene.read_text().replace('method = "esdirk3"', 'method = "rk4"\nstep_ms = 0.1\nerror_estimate = false')
    scene.write_text(text)
    out = tmp_path / "sw"
    r = _hcm("sweep", str(scene), "--param", "numerics.step_ms=0.1:0.5:2", "--param", "supply.pressure_kPa=40:150:2",
             "--workers", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    rows = _rows(out)
    assert [row["index"] for row in rows] == ["0", "1", "2", "3"]
    by = {(float(row["numerics.step_ms"]), float(row["supply.pressure_kPa"])): row for row in rows}
    for p in (40.0, 150.0):
        assert by[(0.5, p)]["status"] == "failed" and "largest stable step" in by[(0.5, p)]["error"]
    assert by[(0.1, 40.0)]["status"] == "ok" and by[(0.1, 40.0)]["snap_triggered"] == "False"
    assert by[(0.1, 150.0)]["snap_triggered"] == "True"
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 4 and table.schema.field("snap_t_start_s").type == "double"
    assert table.column("snap_triggered").to_pylist() == [False, True, None, None]
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "sweep.json").read_text())["failed"] == 2
    assert not journal_path(out).exists()


@pytest.mark.parametrize("users, expect", [(None, "forkserver"), ("spawn", "spawn"), ("fork", "fork")])
def test_local_workers_fork_from_a_server_unless_the_user_chose_a_method(monkeypatch, users, expect):
    # forkserver where the platform has it (here: Linux); a method named in the user's dask configuration, here its
    # environment variable, is kept, dask's own default (spawn) included when the user names it
    import copy

    import dask.config

    from cosim import sweep_cluster

    key, variable = "distributed.worker.multiprocessing-method", "DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD"
    saved = copy.deepcopy(dask.config.config)
    monkeypatch.delenv(variable, raising=False)
    if users is not None:
        monkeypatch.setenv(variable, users)
    try:
        dask.config.refresh()                      # the defaults (distributed's: spawn) and the user's variable
        assert sweep_cluster._workers_fork_from_a_server() is (users is None)    # True: it set the method
        assert dask.config.get(key) == expect
    finally:
        dask.config.config.clear()
        dask.config.config.update(saved)


SERVER_FIRST = """
import sys
import multiprocessing.forkserver
from cosim import sweep_cluster

def started():
    print("distributed" in sys.modules)
    raise SystemExit(0)

multiprocessing.forkserver.ensure_running = started
sweep_cluster.client_for(workers=1)
print("no server started")
"""


def test_the_local_clusters_forkserver_starts_before_this_process_imports_distributed():
    # cosim/sweep_cluster.py's _start_server: the server imports distributed and numpy beside the sweep's own import
    # of distributed, not after it (as dask would start it, with the first worker)
    env = {k: v for k, v in os.environ.items() if k != "DASK_DISTRIBUTED__WORKER__MULTIPROCESSING_METHOD"}
    done = subprocess.run([sys.executable, "-c", SERVER_FIRST], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False"]


def test_an_interrupted_sweep_resumes_without_redoing_finished_samples(tmp_path):
    # 24 samples of a 0.2 s scene, interrupted once two are journaled: with 6, the other four (tens of ms each) could
    # finish before the signal arrived, which then met the results being written
    n = 24
    scene = short_snap_scene(tmp_path)
    out = tmp_path / "sw"
    args = ["sweep", str(scene), "--param", "chamber.dead_volume_cm3=uniform:3.5:6.5", "--samples", str(n),
            "--seed", "11", "--workers", "1", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    samples = journal_path(out) / "samples.jsonl"
    try:
        deadline = time.monotonic() + 300
        while not (samples.exists() and samples.read_text().count("\n") >= 2):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.1)
        # held first (SIGSTOP acts at once, a Python handler only at the main thread's next bytecode), so that the
        # samples left are still left when the Ctrl-C lands however late this loop saw the journal on a loaded
        # machine (readme-check's suite once saw all 24 finish first: exit 0); tasks the workers finish meanwhile are
        # in flight, as at any Ctrl-C
        proc.send_signal(signal.SIGSTOP)
        proc.send_signal(signal.SIGINT)
        proc.send_signal(signal.SIGCONT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and "rerun the same command to resume" in err
    assert not out.exists()
    before = {json.loads(line)["index"]: json.loads(line) for line in samples.read_text().splitlines()}
    assert 2 <= len(before) < n
    r = _hcm(*args)
    assert r.returncode == 0, r.stderr
    assert f"resuming: {len(before)} of {n}" in r.stderr
    rows = _rows(out)
    assert len(rows) == n and all(row["status"] == "ok" for row in rows)
    for row in rows:
        i = int(row["index"])
        if i in before:        # kept, not redone: the same worker process and finishing time as before
            assert (row["worker"], row["finished_utc"]) == (before[i]["worker"], before[i]["finished_utc"])
    plan = sweep.make_plan([sweep.parse_param(args[3])], samples=n, seed=11)
    assert [float(row["chamber.dead_volume_cm3"]) for row in rows] == \
        [plan.values(i)["chamber.dead_volume_cm3"] for i in range(n)]
    assert not journal_path(out).exists()


def test_a_sweep_interrupted_while_its_results_are_written_keeps_its_samples(tmp_path, monkeypatch, capsys):
    # Ctrl-C after the last sample, while the results are written: the half-written folder goes, the journal with
    # every sample stays, the user is told to rerun, and the rerun writes the results without running a sample.
    # In process, the samples run here (no cluster).
    from cosim import cli, sweep_cluster, sweep_report

    def run_here(client, scene_path, plan, journal, progress=None):
        for i in range(plan.samples):
            if i not in journal.done:
                scene, row = sweep.build_sample(scene_path, plan, i)
                journal.record(sweep.run_sample(scene, row))
        return 0.0

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    scene = short_snap_scene(tmp_path)
    out = tmp_path / "sw"
    args = ["sweep", str(scene), "--param", "chamber.dead_volume_cm3=uniform:3.5:6.5", "--samples", "3",
            "--seed", "11", "--workers", "1", "--no-progress", "--out", str(out)]
    monkeypatch.setattr(sweep_cluster, "client_for", lambda scheduler, workers: (None, None))
    monkeypatch.setattr(sweep_cluster, "run", run_here)
    monkeypatch.setattr(sweep_report, "write_csv", interrupted)
    assert cli.main(args) == 130
    err = capsys.readouterr().err
    assert "interrupted: 3 of 3 samples are kept" in err and "rerun the same command to resume" in err
    assert not out.exists() and len((journal_path(out) / "samples.jsonl").read_text().splitlines()) == 3
    monkeypatch.undo()
    monkeypatch.setattr(sweep_cluster, "run", lambda *a, **k: pytest.fail("a finished sample was run again"))
    assert cli.main(args) == 0
    assert "resuming: 3 of 3" in capsys.readouterr().err
    assert len(_rows(out)) == 3 and not journal_path(out).exists()


def test_another_sweeps_journal_is_never_resumed_nor_removed(tmp_path):
    scene = short_snap_scene(tmp_path)
    out = tmp_path / "sw"
    journal = journal_path(out)
    journal.mkdir()
    (journal / "journal.json").write_text(json.dumps({"format": 1, "verb": "hcm sweep", "key": "other",
                                                      "command": "hcm sweep other.toml ..."}))
    r = _hcm("sweep", str(scene), "--param", "supply.pressure_kPa=60:200:2", "--out", str(out), timeout=120)
    assert r.returncode == 2 and "waits to resume" in r.stderr and "hcm sweep other.toml" in r.stderr
    assert (journal / "journal.json").exists() and not out.exists()


def test_bad_sweep_input_is_one_line_and_writes_nothing(tmp_path):
    for extra, words in ((["--param", "supply.pressure_kPa=60:3000:3"], "supply.pressure_kPa = 3000 is refused"),
                         (["--param", "supply.pressure_kPa=normal:100:10"], "needs --samples"),
                         (["--param", "supply.pressure_kPa=60:200:3", "--workers", "0"], "--workers 0")):
        r = _hcm("sweep", str(SNAP), *extra, "--out", str(tmp_path / "x"), timeout=120)
        assert r.returncode == 2 and words in r.stderr and r.stderr.count("\n") == 1, r.stderr
        assert not (tmp_path / "x").exists() and not journal_path(tmp_path / "x").exists()


def test_sweep_on_dask_scheduler_and_worker_processes(tmp_path):
    """`dask scheduler` and `dask worker` started here on 127.0.0.1 (a cluster the user points --scheduler at)."""
    scene = short_snap_scene(tmp_path)
    info = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(info)], cwd=tmp_path, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not info.exists() or not info.read_text().strip():
            assert time.monotonic() < deadline and procs[0].poll() is None
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                       "--host", "127.0.0.1", "--no-dashboard"], cwd=ROOT, env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        out = tmp_path / "sw"
        r = _hcm("sweep", str(scene), "--param", "supply.pressure_kPa=80:160:2", "--scheduler", address,
                 "--no-progress", "--out", str(out), timeout=300)
        assert r.returncode == 0, r.stderr
        rows = _rows(out)
        assert [row["status"] for row in rows] == ["ok", "ok"]
        # a lower supply fills the chamber to the snap more slowly: a later onset
        assert float(rows[0]["snap_t_start_s"]) > float(rows[1]["snap_t_start_s"])
        assert json.loads((out / "sweep.json").read_text())["scheduler"] == address
    finally:
        # The worker first, then the scheduler: a worker whose scheduler stops under it retries for 8 s before it exits
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_a_scheduler_nobody_listens_on_is_refused_at_once(tmp_path):
    """A port with no scheduler behind it: one error line naming --scheduler, nothing written, and no 30 s of
    dask's retries (the plain TCP probe is refused at once on loopback)."""
    import socket

    with socket.socket() as s:                   # a free port on loopback, closed again: nobody listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    r = _hcm("sweep", str(SNAP), "--param", "supply.pressure_kPa=80:160:2", "--scheduler", address,
             "--no-progress", "--out", str(tmp_path / "x"), timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and f"--scheduler {address}: cannot connect" in errors[0], r.stderr
    assert not (tmp_path / "x").exists() and not journal_path(tmp_path / "x").exists()
