"""The run's summary: what happened in a scene, from its recorded time series (summary.json's sections).

``summarize`` is called by ``cosim.run`` once per pass; ``static_reference`` gives the model's static gaps, band and
snap pressure that the summary's definitions use.
"""

import math

import numpy as np

from cosim import analysis
from plant_models.signals import INPUTS


def static_reference(scene):
    """The model's static gaps, band and snap pressure that the summary's definitions use (docs/architecture.md)."""
    if scene.finger == "pymunk":
        from plant_models.gripper_pymunk import reference
        return reference(scene.params, scene.chain, scene.payload)
    from plant_models.finger_rom import static_reference
    return static_reference(scene.params)


def summarize(scene, t, columns, wall, cpu, stats, numerics):
    """summary.json for one pass: only the sections and keys the scene has (no pressures without chambers)."""
    ref = static_reference(scene)
    col = {k: v for k, (_, v) in columns.items()}
    pressure = col.get("chamber_pressure")
    band = ref.band
    gap = col["finger_gap"]
    closed = col["finger_closed"].astype(bool)
    snap = analysis.snap(t, gap, pressure, ref.gap_leave, col["pad_contact"],
                         ref.snap_pressure if pressure is not None else None,
                         col.get("left_open_time"), col.get("contact_time"))
    grasps, releases = analysis.grasps_and_releases(t, gap, closed, col["pad_contact"], ref.gap_leave,
                                                    ref.gap_open, band, pressure, col.get("left_open_time"),
                                                    col.get("contact_time"))
    summary = {
        "scene": {"name": scene.name, "file": str(scene.path), "plant": scene.plant, "finger": scene.finger},
        "run": {"sim_time_s": float(t[-1] - t[0]), "wall_time_s": wall, "cpu_time_s": cpu,
                "real_time_factor": float((t[-1] - t[0]) / wall) if wall > 0 else None},
        "snap": snap,
        "grasps": grasps,
        "releases": releases,
        "gap": {"open_mm": float(gap[0] * 1e3),
                "closed_mm": float(gap[-1] * 1e3) if closed[-1] else None,     # each grasp's: under grasps
                "final_mm": float(gap[-1] * 1e3),
                "model_open_mm": ref.gap_open * 1e3, "model_closed_mm": ref.gap_closed * 1e3,
                "model_leave_mm": ref.gap_leave * 1e3, "band_mm": band * 1e3},
        "hold": _with_pull(_hold(scene, t, col, closed), pull_section(scene, t, col)),
        "payload": payload_section(scene, col),
        **fabric_section(scene, t, col),
        "model": {"finger": scene.finger, **_fingers_simulated(scene, stats), **_drive(scene, ref)},
        "numerics": {"method": numerics.method, "step_s": numerics.step,
                     "macro_step_s": scene.macro_step,
                     **{k: _plain(v) for k, v in stats.items() if k not in ("fingers_simulated", "mirrored")},
                     **_numerics_note(stats)},
    }
    if has_pneumatics(scene):
        summary["energy"] = {"valve_energy_J": float(col["valve_energy"][-1]),
                             "air_mass_used_mg": float(col["air_mass_used"][-1] * 1e6)}
    return summary


SUMMARY_SIGNALS = ("finger_gap", "finger_closed", "pad_contact", "chamber_pressure", "valve_energy",
                   "air_mass_used", "valve_power", "payload_slip", "payload_held", "squeeze_force",
                   "left_open_time", "contact_time", "payload_pull", "payload_pulled_out", "payload_sheets_lifted",
                   "payload_top_sheet_only")
"""The plant outputs :func:`summarize` and the error estimate read (the rest of a long run is only streamed)."""
KEEP = (tuple(f"plant.{name}" for name in SUMMARY_SIGNALS)
        + tuple(f"{source}.{name}" for source in ("schedule", "firmware") for name in INPUTS))
"""The same as record names ("block.port"), for ``cosim.recorder.StreamingRecorder(keep=...)``; the plant's inputs
as their source drove them, for the error estimate's replay."""

_CLOSING = ("chamber_pressure", "chamber_temperature", "inlet_valve_opening", "exhaust_valve_opening",
            "inlet_valve_cmd", "exhaust_valve_cmd")
_RELEASE = ("release_chamber_pressure", "release_inlet_valve_opening", "release_exhaust_valve_opening",
            "release_inlet_valve_cmd", "release_exhaust_valve_cmd")
_PNEUMATIC = ("air_mass_used", "valve_energy", "valve_power")
_PAYLOAD = ("payload_held", "payload_slip", "payload_height")
_PULL = ("payload_pull", "payload_pulled_out")                   # a [pull] test's
_FABRIC = ("payload_sheets_lifted", "payload_top_sheet_only")    # a [fabric]'s
_DRIVE = ("drive_angle", "drive_force")                          # a [drive]'s


def has_pneumatics(scene):
    """The scene has a chamber with bending units (the motor scenes have none)."""
    return scene.params.close_chamber.units > 0 or scene.params.release_chamber.units > 0


def absent_signals(scene):
    """Plant outputs and inputs a scene does not have, left out of its time series, summary and plot: a chamber
    without bending units and its valves; valve energy and air without any chamber; payload signals without one."""
    absent = set()
    if scene.params.close_chamber.units == 0:
        absent.update(_CLOSING)
    if scene.params.release_chamber.units == 0:
        absent.update(_RELEASE)
    if not has_pneumatics(scene):
        absent.update(_PNEUMATIC)
    if not has_payload(scene):
        absent.update(_PAYLOAD)
    if getattr(scene, "pull", None) is None:
        absent.update(_PULL)
    if getattr(scene.payload, "kind", None) != "fabric":
        absent.update(_FABRIC)
    if getattr(scene, "drive", None) is None:
        absent.update(_DRIVE)
    return absent


def _hold(scene, t, col, closed):
    """The hold section: energy and air only for a pneumatic scene; the motor's push counts as drive on."""
    motor = scene.params.motor
    drive_off = (t < motor.t_on) | (t >= motor.t_off) if motor.force > 0.0 else np.ones(len(t), bool)
    if has_pneumatics(scene):
        drive_off &= col["valve_power"] == 0.0
        return analysis.hold(t, closed, drive_off, col["valve_energy"], col["air_mass_used"])
    return analysis.hold(t, closed, drive_off)


def _drive(scene, ref):
    """The model section's drive: the static snap pressure and the supply (pneumatic), the motor's constant push,
    the servo drive's stall torque and crank."""
    out = {}
    if has_pneumatics(scene):
        out["snap_pressure_kPa"] = ref.snap_pressure / 1e3
        out["supply_pressure_kPa"] = (scene.params.env.supply_pressure - scene.params.env.atmosphere_pressure) / 1e3
    if scene.params.motor.force > 0.0:
        out["motor_push_N"] = scene.params.motor.force
    drive = getattr(scene, "drive", None)
    if drive is not None:
        out["drive"] = {"stall_torque_Nm": drive.stall_torque, "crank_radius_mm": drive.crank_radius * 1e3,
                        "rod_length_mm": drive.rod_length * 1e3}
    return out


def _numerics_note(stats):
    n = stats.get("substeps_for_stability", 0)
    if not n:
        return {}
    return {"note": f"explicit rk4: {n} steps were sub-stepped to stay within its stability limit "
                    f"(docs/numerics.md)"}


def _fingers_simulated(scene, stats):
    """How many fingers the plant simulated: the reduced-order pair is mirrored by construction; the pymunk plant
    says (an FMU block keeps no statistics: the scene's payload decides, as in plant_models.pymunk_finger)."""
    if scene.finger == "rom":
        return {"fingers_simulated": 1, "mirrored": True}
    if "fingers_simulated" in stats:
        return {"fingers_simulated": int(stats["fingers_simulated"]), "mirrored": bool(stats["mirrored"])}
    return {"fingers_simulated": 1 if scene.payload is None else 2, "mirrored": scene.payload is None}

def _with_pull(hold, pull):
    return {**(hold or {}), **pull} if pull else hold


def pull_section(scene, t, col):
    """The pull test's keys of summary.hold (plant_models.grasp.pull_summary); none without a [pull]."""
    if getattr(scene, "pull", None) is None:
        return {}
    from plant_models.grasp import pull_summary
    pull = pull_summary(t, col["payload_pull"], col["payload_pulled_out"], scene.pull.t_start)
    if scene.pull.end_run:
        pull["run_ended_at_pull_out"] = pull["pulled_out"]      # [pull] end_at_pull_out: the gauge has read
    return pull


def fabric_section(scene, t, col):
    """summary.fabric for a scene with [fabric] (plant_models.grasp.fabric_summary); none without."""
    if getattr(scene.payload, "kind", None) != "fabric":
        return {}
    from plant_models.grasp import fabric_summary
    return {"fabric": fabric_summary(scene.payload, col["payload_sheets_lifted"], col["payload_top_sheet_only"],
                                     pull_section(scene, t, col) or None)}


def payload_section(scene, col):
    """The summary's payload block (None without a payload); capacity_g is filled by `hcm capacity` only.

    pymunk fingers: held = at the end the payload is off the table, touched by a pad, and has slipped less than the
    scene's slip limit relative to the base since the lift began. Reduced-order finger: static friction
    ``2 mu F >= m g`` between the pads at the end, no slip model.
    """
    if not has_payload(scene) or getattr(scene.payload, "kind", None) == "fabric":    # its own summary.fabric
        return None
    fp = scene.params.finger
    if scene.finger == "pymunk":
        slip = float(col["payload_slip"][-1])
        held = bool(col["payload_held"][-1]) and abs(slip) < scene.slip_limit
        return {"mass_g": scene.payload.mass * 1e3, "held": held, "slip_mm": slip * 1e3, "capacity_g": None,
                "kind": scene.payload.kind, "squeeze_N": float(col["squeeze_force"][-1])}
    return {"mass_g": fp.payload_mass * 1e3, "held": bool(col["payload_held"][-1]), "slip_mm": None,
            "capacity_g": None, "kind": "cylinder (static friction, reduced-order finger)",
            "squeeze_N": float(col["squeeze_force"][-1])}


def has_payload(scene):
    """The scene has a payload: a [payload] body (pymunk fingers), or a mass and diameter (reduced-order finger)."""
    if scene.finger == "pymunk":
        return scene.payload is not None
    fp = scene.params.finger
    return fp.payload_mass > 0.0 and fp.payload_diameter > 0.0


def _plain(v):
    return float(v) if isinstance(v, (float, np.floating)) and math.isfinite(v) else v
