"""Run a scene: build only the blocks it names, wire them in a diagram, step the master, analyse the result.

``run_scene(scene)`` returns a :class:`RunResult` (time series in SI and the summary dict); writing files is
``cosim.output``'s job, so a run that fails writes nothing.
"""

import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from cosim import analysis
from cosim.blocks import PythonBlock
from cosim.errors import NumericalError, SceneError
from cosim.master import Diagram, Master, MasterSettings
from cosim.schedule import Schedule
from plant_models.errors import PlantNumericalError
from plant_models.gripper import INPUTS, OUTPUTS, GripperModel

RECORDED = ("chamber_pressure", "release_chamber_pressure", "chamber_temperature", "finger_gap",
            "finger_deflection", "finger_velocity", "finger_closed", "squeeze_force", "push_force",
            "air_mass_used", "valve_energy", "valve_power", "payload_held",
            "inlet_valve_opening", "exhaust_valve_opening", "release_inlet_valve_opening",
            "release_exhaust_valve_opening")


@dataclass
class RunResult:
    time: np.ndarray          # s
    columns: dict             # name -> (unit, array), SI
    summary: dict
    scene: object


class Progress:
    """A port-less block that advances a tqdm bar with simulated time (only built on a terminal)."""

    INPUTS = OUTPUTS = ()

    def __init__(self, duration):
        from tqdm import tqdm
        self.bar = tqdm(total=duration, unit="sim s", bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} s "
                        "[{elapsed}<{remaining}]", file=sys.stderr)

    def set_input(self, name, value):
        raise KeyError(name)

    def output(self, name):
        raise KeyError(name)

    def do_step(self, t, h):
        self.bar.n = t + h
        self.bar.refresh()

    def close(self):
        self.bar.close()


def build_plant_block(scene):
    if scene.plant == "fmu":
        raise SceneError(f"{scene.path}: plant = 'fmu' is not available in this build yet")
    if scene.finger != "rom":
        raise SceneError(f"{scene.path}: finger = {scene.finger!r} is not available in this build yet")
    from plant_models.gripper import GripperPlant
    return PythonBlock("plant", GripperPlant(scene.params, scene.numerics))


def run_scene(scene, progress=None):
    """Simulate a validated scene; raises NumericalError (nothing written) when the integration fails."""
    progress = sys.stderr.isatty() if progress is None else progress
    diagram = Diagram()
    plant = diagram.add(build_plant_block(scene))
    diagram.add(PythonBlock("schedule", Schedule(scene.commands, INPUTS)))
    for name in INPUTS:
        diagram.connect(f"schedule.{name}", f"plant.{name}")
    bar = None
    if progress:
        bar = Progress(scene.duration)
        diagram.add(PythonBlock("progress", bar))
    record = [f"plant.{n}" for n in RECORDED] + [f"schedule.{n}" for n in INPUTS]
    settings = MasterSettings(step=scene.macro_step, stop_time=scene.duration, record=record)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        result = Master(diagram, settings).run()
    except PlantNumericalError as exc:
        raise NumericalError(f"{scene.path}: {exc}") from exc
    finally:
        if bar is not None:
            bar.close()
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    columns = {}
    for name in RECORDED:
        columns[name] = (OUTPUTS[name][0], np.asarray(result[f"plant.{name}"], dtype=float))
    for name in INPUTS:
        columns[name] = ("1", np.asarray(result[f"schedule.{name}"], dtype=float))
    _check_finite(scene, result.time, columns)
    summary = summarize(scene, result.time, columns, wall, cpu, plant)
    return RunResult(result.time, columns, summary, scene)


def _check_finite(scene, t, columns):
    for name, (_, values) in columns.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise NumericalError(f"{scene.path}: {name} is not finite at t = {t[bad[0]]:.6g} s: the run blew up")


def summarize(scene, t, columns, wall, cpu, plant_block):
    model = GripperModel(scene.params)
    col = {k: v for k, (_, v) in columns.items()}
    band = model.band()
    snap = analysis.snap(t, col["finger_gap"], col["chamber_pressure"], model.gap_leave, model.gap_closed, band)
    closed = col["finger_gap"] <= model.gap_closed + band
    hold = analysis.hold(t, closed, col["valve_energy"], col["air_mass_used"], col["valve_power"] == 0.0)
    stats = getattr(getattr(plant_block, "obj", None), "stats", {})
    fp = scene.params.finger
    payload = None
    if fp.payload_mass > 0.0 and fp.payload_diameter > 0.0:
        payload = {"mass_g": fp.payload_mass * 1e3, "held": bool(col["payload_held"][-1]), "slip_mm": None,
                   "model": "static friction between the pads (reduced-order finger)"}
    return {
        "scene": {"name": scene.name, "file": str(scene.path), "plant": scene.plant, "finger": scene.finger},
        "run": {"sim_time_s": float(t[-1] - t[0]), "wall_time_s": wall, "cpu_time_s": cpu,
                "real_time_factor": float((t[-1] - t[0]) / wall) if wall > 0 else None},
        "snap": snap,
        "gap": {"open_mm": float(col["finger_gap"][0] * 1e3),
                "closed_mm": float(col["finger_gap"][-1] * 1e3) if closed[-1] else None,
                "model_open_mm": model.gap_open * 1e3, "model_closed_mm": model.gap_closed * 1e3,
                "model_leave_mm": model.gap_leave * 1e3,
                "band_mm": band * 1e3},
        "hold": hold,
        "payload": payload,
        "energy": {"valve_energy_J": float(col["valve_energy"][-1]),
                   "air_mass_used_mg": float(col["air_mass_used"][-1] * 1e6)},
        "model": {"snap_pressure_kPa": model.snap_pressure() / 1e3,
                  "supply_pressure_kPa": (scene.params.env.supply_pressure
                                          - scene.params.env.atmosphere_pressure) / 1e3},
        "numerics": {"method": scene.numerics.method, "step_s": scene.numerics.step,
                     "macro_step_s": scene.macro_step, **{k: _plain(v) for k, v in stats.items()}},
    }


def _plain(v):
    return float(v) if isinstance(v, (float, np.floating)) and math.isfinite(v) else v
