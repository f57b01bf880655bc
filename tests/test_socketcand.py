"""The rig served over socketcand (``hcm rig serve``), on loopback only, every wait bounded.

* the protocol text against python-can's own client converters;
* a :class:`RigService` in this process (its master loop in a thread) with python-can ``socketcand`` clients:
  handshake, telemetry, several clients, a wrong channel, garbage and disconnects dropped while the rig goes on;
* ``hcm rig serve`` as a process: ``hcm bench --interface socketcand`` grasps and releases through it, the plain
  python-can + cantools example sees the snap and its pressure trace matches an in-process run of the same rig
  within the pacing jitter the served rig itself reports; SIGTERM stops it with complete logs and exit 0; bad input
  is one line.

Servers listen on port 0 (the system picks a free port; the server prints it). Subprocesses are killed in
``finally``.
"""

import contextlib
import importlib.util
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
from can.interfaces.socketcand import socketcand as pc_socketcand

from cosim import socketcand
from cosim.rig_build import build_rig
from cosim.rig_service import RigService

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "socketcand_grasp.py"
pytestmark = pytest.mark.timeout(120)


# --- the protocol text ----------------------------------------------------------------------------------------------
def test_send_lines_of_python_cans_client_parse_back():
    for msg in (can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\xab"),
                can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=bytes(8)),
                can.Message(arbitration_id=0x7, is_extended_id=False, data=b""),
                can.Message(arbitration_id=0x10, is_extended_id=False, is_fd=True, data=bytes(range(64)))):
        line = pc_socketcand.convert_can_message_to_ascii_message(msg)
        (words,) = socketcand.Tokenizer().feed(line.encode())
        got = socketcand.parse_send(words)
        assert (got.arbitration_id, got.is_extended_id, bytes(got.data)) == \
               (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
        assert got.is_fd == (len(msg.data) > 8)


def test_frame_lines_parse_with_python_cans_client():
    for msg in (can.Message(timestamp=1767225600.000250, arbitration_id=0x200, is_extended_id=False,
                            data=b"\x00\xff\x10"),
                can.Message(timestamp=1767225601.999999, arbitration_id=0x56789, is_extended_id=True, data=b""),
                can.Message(timestamp=1767225602.5, arbitration_id=0x20, is_fd=True, data=bytes(range(48)))):
        got = pc_socketcand.convert_ascii_message_to_can_message(socketcand.format_frame(msg))
        assert (got.arbitration_id, got.is_extended_id, bytes(got.data)) == \
               (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
        assert got.timestamp == pytest.approx(msg.timestamp, abs=1e-6)
    error = can.Message(timestamp=5.0, is_error_frame=True)
    assert pc_socketcand.convert_ascii_message_to_can_message(socketcand.format_frame(error)).is_error_frame


def test_tokenizer_keeps_partial_commands_and_refuses_garbage():
    tokens = socketcand.Tokenizer()
    assert tokens.feed(b"< send 1 1 ") == []
    assert tokens.feed(b"ff >< echo >") == [["send", "1", "1", "ff"], ["echo"]]
    for bad in (b"hello", b"< >", "< s\u00e9nd >".encode(), b"<" + b"x" * 300, b"< send 1 >",
                b"< send 1 2 ff >", b"< send 800 0 >", b"< send zz 0 >", b"< send 1 9 " + b"0 " * 9 + b">"):
        with pytest.raises(socketcand.ProtocolError):
            for words in socketcand.Tokenizer().feed(bad):
                socketcand.parse_send(words)


# --- a service in this process --------------------------------------------------------------------------------------
@contextlib.contextmanager
def service_in_thread(pace=1.0):
    """A default rig served on 127.0.0.1:<free port>, channel can0, its master loop in a thread."""
    service = RigService(build_rig(channel="can0").rig, port=0, channel="can0", pace=pace)
    stop = threading.Event()
    service.start()
    service.warm_up()
    loop = threading.Thread(target=service.run, kwargs={"stop": stop}, daemon=True)
    loop.start()
    try:
        yield service
    finally:
        stop.set()
        loop.join(10.0)
        service.close()
        service.rig.close()


def client(service, channel="can0"):
    host, port = service.address
    return can.Bus(interface="socketcand", host=host, port=port, channel=channel)


def recv_id(bus, arbitration_id, timeout=5.0):
    """The first frame with ``arbitration_id`` within ``timeout`` wall seconds, or None."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == arbitration_id:
            return msg
    return None


TELEMETRY_ID, STATUS_ID = 0x200, 0x210


def test_python_can_client_receives_the_rigs_telemetry_stamped_on_its_clock():
    with service_in_thread() as service:
        with client(service) as bus:
            first = recv_id(bus, TELEMETRY_ID)
            second = recv_id(bus, TELEMETRY_ID)
            assert first is not None and second is not None and len(first.data) == 8
            period = 10e-3  # the DBC's HCM_Telemetry cycle time, sent on the firmware's 1 ms grid
            stuffing = 24 * 2e-6  # two 8-byte frames differ by at most 24 stuff bits at 500 kbit/s (Davis et al.)
            assert second.timestamp - first.timestamp == pytest.approx(period, abs=stuffing)
            # stamped epoch + t: at 1x within the pacing lag of the wall clock (plus this process's scheduling)
            assert abs(first.timestamp - time.time()) < 2.0


def test_a_frame_sent_right_after_another_clients_handshake_reaches_it(monkeypatch):
    # The join is queued for the master loop before the client hears its last < ok >, so a frame another client sends
    # once that handshake is done is queued after it. (It was queued after the ok: a reader thread descheduled
    # between the two let the frame reach the bus before the new client's node, and the client never saw it; once in
    # about twelve runs on a loaded machine.) Here every join is delayed 0.3 s on its way into the queue.
    class SlowJoins(queue.Queue):
        def put(self, item, *args, **kwargs):
            if item[0] == "join":
                time.sleep(0.3)
            super().put(item, *args, **kwargs)

    with service_in_thread() as service:
        service._inbox = SlowJoins()
        with client(service) as a, client(service) as b:
            a.send(can.Message(arbitration_id=0x3AD, is_extended_id=False, data=b"\x07"))
            got = recv_id(b, 0x3AD)
            assert got is not None and bytes(got.data) == b"\x07"


def test_several_clients_see_each_others_frames_and_a_bad_one_is_dropped():
    with service_in_thread() as service:
        with client(service) as a, client(service) as b:
            a.send(can.Message(arbitration_id=0x3AB, is_extended_id=False, data=b"\x01\x02\x03"))
            got = recv_id(b, 0x3AB)
            assert got is not None and bytes(got.data) == b"\x01\x02\x03"
            a.send(can.Message(arbitration_id=0x3AC, is_extended_id=False, is_fd=True, data=bytes(range(12))))
            got = recv_id(b, 0x3AC)
            assert got is not None and bytes(got.data) == bytes(range(12))  # an FD frame on the simulated wire
            assert recv_id(a, 0x3AB, timeout=0.2) is None  # no echo of one's own frames
            with pytest.raises(can.CanError, match="error"):
                client(service, channel="can1")
            raw = socket.create_connection(service.address, timeout=5.0)
            assert raw.recv(64) == b"< hi >"
            raw.sendall(b"< open can0 >")
            assert raw.recv(64) == b"< ok >"
            raw.sendall(b"< rawmode >")
            assert raw.recv(6) == b"< ok >"        # frames may follow in the same read once SETTLE_S has passed
            raw.sendall(b"this is not socketcand\n")
            raw.settimeout(5.0)
            with contextlib.suppress(ConnectionResetError):
                while raw.recv(4096):  # frames forwarded until the rig drops it, then end of stream
                    pass
            raw.close()
            silent = socket.create_connection(service.address, timeout=5.0)
            silent.close()  # disconnects during the handshake
            # the rig goes on: the other clients still get telemetry and frames
            assert recv_id(b, TELEMETRY_ID) is not None
            a.send(can.Message(arbitration_id=0x3AD, is_extended_id=False, data=b""))
            assert recv_id(b, 0x3AD) is not None
        deadline = time.monotonic() + 10.0      # the silent client is accepted by the server's own thread
        while len(service.summary()["clients"]) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        summary = service.summary()
    clients = summary["clients"]
    assert len(clients) == 5
    assert any("protocol error" in (c["dropped"] or "") for c in clients)
    assert any("can1" in (c["dropped"] or "") for c in clients)
    sender = clients[0]
    assert sender["frames_in"] == 3 and sender["latency"]["count"] == 3
    assert summary["steps"]["count"] > 0 and summary["steps"]["overruns"] <= summary["steps"]["count"]


# --- hcm rig serve as a process -------------------------------------------------------------------------------------
def _lines(stream, into):
    for line in stream:
        into.put(line)


@contextlib.contextmanager
def served(*args, ready_timeout=60.0):
    """``hcm rig serve --port 0 ARGS`` in a subprocess; yields (process, port, stdout lines queue, stderr list)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "rig", "serve", "--port", "0", *map(str, args)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = queue.Queue(), queue.Queue()
    for stream, into in ((proc.stdout, out), (proc.stderr, err)):
        threading.Thread(target=_lines, args=(stream, into), daemon=True).start()
    try:
        deadline, port = time.monotonic() + ready_timeout, None
        while port is None:
            try:
                line = out.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"hcm rig serve did not announce its port within {ready_timeout:g} s: "
                            f"{list(err.queue)}")
            found = re.search(r"socketcand 127\.0\.0\.1:(\d+)", line)
            port = int(found.group(1)) if found else None
        yield proc, port, out, err
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(30)


def stop(proc, timeout=30.0):
    proc.send_signal(signal.SIGTERM)
    return proc.wait(timeout)


def run_bench(port, command, log_dir):
    env = dict(os.environ, CAN_CONFIG=json.dumps({"host": "127.0.0.1", "port": port}))
    return subprocess.run([sys.executable, "-m", "cosim.cli", "bench", "--interface", "socketcand", "--channel",
                           "can0", "--log-dir", str(log_dir), command], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=60)


def test_hcm_bench_grasps_and_releases_a_served_rig_and_sigterm_stops_it_cleanly(tmp_path):
    logs = tmp_path / "rig"
    with served("--log-dir", logs) as (proc, port, out, err):
        grasp = run_bench(port, "grasp", tmp_path / "grasp")
        assert grasp.returncode == 0, grasp.stdout + grasp.stderr
        assert "grasp: HOLDING" in grasp.stdout
        release = run_bench(port, "release", tmp_path / "release")
        assert release.returncode == 0, release.stdout + release.stderr
        assert "release: OPEN" in release.stdout
        assert stop(proc) == 0
    summary = json.loads((logs / "summary.json").read_text())
    assert summary["stopped_by"] == "interrupt"
    assert summary["address"] == {"host": "127.0.0.1", "port": port}  # loopback unless --host says otherwise
    assert len(summary["clients"]) == 2 and all(c["dropped"].startswith("disconnected") for c in summary["clients"])
    assert all(c["frames_in"] > 0 and c["latency"]["p50_s"] > 0 for c in summary["clients"])
    # OPEN; or, once the last bench has been gone for the firmware's 100 ms watchdog timeout, COMMAND_TIMEOUT
    assert summary["firmware"] in ({"state": "OPEN", "fault": "NONE"}, {"state": "FAULT", "fault": "COMMAND_TIMEOUT"})
    frames = list(can.ASCReader(str(logs / "can.asc")))
    ids = {m.arbitration_id for m in frames}
    assert {0x100, 0x110, 0x200, 0x210} <= ids  # command, heartbeat, telemetry, status: the whole bus
    assert sorted(p.name for p in logs.iterdir()) == ["can.asc", "hcm-manifest.json", "summary.json"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left


def _example():
    spec = importlib.util.spec_from_file_location("socketcand_grasp", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def reference_run(grasp_at, record):
    """The same default rig in process, on simulated time: heartbeats at the DBC's period, GRASP at ``grasp_at``
    (s); returns (t, closing-chamber pressure Pa) at every firmware step, with t relative to the GRASP."""
    import cantools

    example = _example()
    built = build_rig(channel="can0")
    rig = built.rig
    bus = can.Bus(interface="hcmsim", channel="can0", network=rig.network, ignore_config=True)
    node = example.Node(bus, cantools.database.load_file(str(example.DBC)))
    period = node.db.get_message_by_name("HCM_Heartbeat").cycle_time / 1e3
    times, pressures, next_beat, sent = [], [], 0.0, False
    while rig.time < grasp_at + record:
        if rig.time >= next_beat - 1e-9:
            node.send("HCM_Heartbeat")
            next_beat += period
        if not sent and rig.time >= grasp_at - 1e-9:
            node.send("HCM_Command", Request="GRASP", Mode="BANG_BANG", ClosingTarget=150e3, ReleaseTarget=150e3)
            sent, grasp_at = True, rig.time
        rig.step()
        times.append(rig.time - grasp_at)
        pressures.append(rig.plant.outputs()["chamber_pressure"])
        while bus.recv(0) is not None:
            pass
    bus.shutdown()
    rig.close()
    return np.array(times), np.array(pressures)


def test_plain_python_can_script_sees_the_snap_and_matches_an_in_process_run(tmp_path):
    logs = tmp_path / "rig"
    with served("--log-dir", logs) as (proc, port, out, err):
        result = subprocess.run([sys.executable, str(EXAMPLE), "--port", str(port), "--record", "0.5", "--json"],
                                capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert result.returncode == 0, result.stderr
        assert stop(proc) == 0
    served_run = json.loads(result.stdout)
    trace = served_run["trace"]
    states = [state for _, state, _ in trace]
    assert "SNAPPED" in states and states[-1] == "HOLDING"  # the snap, seen in the telemetry
    summary = json.loads((logs / "summary.json").read_text())
    steps, latency = summary["steps"], summary["clients"][0]["latency"]
    # where the GRASP landed on the simulated clock relative to its send (wall): within the pacing jitter, i.e. one
    # step (it enters at the end of the step being waited for) plus the socket-to-bus latency, or up to the
    # loop's worst lag behind the wall clock; the frames are stamped epoch + t, the epoch taken at the pacing start
    dt = summary["dt_s"]
    jitter = dt + latency["max_s"] + steps["max_lag_s"] + 0.3e-3  # + the frame's own wire time (~0.25 ms)
    t_ref, p_ref = reference_run(grasp_at=0.3, record=0.6)
    # telemetry: the firmware's filtered reading (tau 1 ms: a 3 ms lag bound) of a sensor with 100 Pa rms noise,
    # 12-bit ADC (91.6 Pa per count), sent with 10 Pa resolution (cosim/simhal.py, firmware_py/config.json, DBC)
    lag = 3 * 1e-3 + dt
    p_tol = 5 * 100.0 + 91.6 + 10.0
    checked = 0
    for stamp, _, pressure in trace:
        tau = stamp - served_run["grasp_sent_unix"]
        window = (t_ref >= tau - jitter - lag) & (t_ref <= tau + jitter)
        if not window.any() or tau > 0.5:
            continue
        lo, hi = p_ref[window].min() - p_tol, p_ref[window].max() + p_tol
        assert lo <= pressure <= hi, (tau, pressure, lo, hi, jitter)
        checked += 1
    assert checked >= 30  # 10 ms telemetry over 0.5 s
    assert max(p for _, _, p in trace) > 100e3  # the trace covers the inflation, not only the rest state


def test_pace_and_duration_for_scripted_runs_with_a_blf_log(tmp_path):
    logs = tmp_path / "rig"
    with served("--pace", "10", "--duration", "0.5", "--log-dir", logs, "--can-log", "can.blf") as (proc, port, _, _):
        assert proc.wait(60) == 0  # stops by itself after 0.5 s of simulated time
    summary = json.loads((logs / "summary.json").read_text())
    assert summary["stopped_by"] == "duration" and summary["pace"] == 10.0
    assert summary["sim_time_s"] == pytest.approx(0.5, abs=1e-9)
    assert summary["steps"]["budget_s"] == pytest.approx(1e-4)
    telemetry = [m for m in can.BLFReader(str(logs / "can.blf")) if m.arbitration_id == TELEMETRY_ID]
    assert len(telemetry) == pytest.approx(0.5 / 10e-3, abs=1)  # every 10 ms of simulated time
    gaps = np.diff([m.timestamp for m in telemetry])
    assert np.all(np.abs(gaps - 10e-3) < 24 * 2e-6)  # stamps in simulated seconds, whatever the pace


def test_a_can_scene_is_served_and_ctrl_c_stops_it(tmp_path):
    logs = tmp_path / "rig"
    with served(ROOT / "scenes" / "can_grasp_release.toml", "--log-dir", logs) as (proc, port, out, _):
        notes = []
        with client_at(port) as bus:
            assert recv_id(bus, TELEMETRY_ID) is not None
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0
        while not out.empty():
            notes.append(out.get())
    summary = json.loads((logs / "summary.json").read_text())
    assert summary["stopped_by"] == "interrupt" and "can_grasp_release" in summary["rig"]
    assert any("[bench] times" in note for note in summary["notes"])
    assert any("rig: log:" in line for line in notes)


def client_at(port):
    return can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0")


def test_a_port_in_use_is_one_line(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        result = subprocess.run([sys.executable, "-m", "cosim.cli", "rig", "serve", "--port", str(port), "--log-dir",
                                 str(tmp_path / "logs")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and f"--port {port}" in lines[0]
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("args, field", [
    (["--pace", "0"], "--pace 0"), (["--pace", "fast"], "--pace fast"), (["--port", "70000"], "--port 70000"),
    (["--host", "999.1.1.1"], "--host 999.1.1.1"), (["--channel", "can 0"], "--channel"),
    (["--duration", "-1"], "--duration -1"), (["--can-log", "x.txt"], "--can-log x.txt"),
    ([str(ROOT / "scenes" / "pneumatic_snap.toml")], "no [can] table"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, args, field):
    result = subprocess.run([sys.executable, "-m", "cosim.cli", "rig", "serve", "--log-dir", str(tmp_path / "logs"),
                             *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and field in lines[0], result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "logs").exists() and not list(tmp_path.iterdir())


def test_python_cans_own_logger_records_the_served_bus(tmp_path):
    """`python -m can.logger -i socketcand` (python-can's tool, unmodified) logs the rig's telemetry to an ASC file."""
    log = tmp_path / "served.asc"
    with service_in_thread() as service:
        host, port = service.address
        proc = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "socketcand", "-c", "can0", "-f", str(log),
                                 "--bus-kwargs", f"host={host}", f"port={port}"], cwd=tmp_path,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and proc.poll() is None and _size(log) < 4096:
                time.sleep(0.1)
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
    assert log.exists(), (out, err)
    frames = list(can.ASCReader(str(log)))
    telemetry = [m for m in frames if m.arbitration_id == TELEMETRY_ID]
    assert len(telemetry) >= 2, (out, err)
    gaps = [b.timestamp - a.timestamp for a, b in zip(telemetry, telemetry[1:])]
    assert all(g > 0 for g in gaps) and min(gaps) == pytest.approx(10e-3, abs=3e-3)    # the DBC's 10 ms cycle


def _size(path):
    return path.stat().st_size if path.exists() else 0
