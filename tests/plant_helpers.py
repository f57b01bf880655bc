"""Shared builders for plant tests: rigid chambers and instant valves, so closed forms apply."""

from dataclasses import replace

from plant_models.chamber import ChamberParams, Environment
from plant_models.gripper import GripperParams, GripperPlant, Numerics
from plant_models.valve import ValveParams

INSTANT = ValveParams(time_constant=0.0, dead_time=0.0)


def rigid_chamber(volume=5e-6, n=1.0, **kw):
    return ChamberParams(dead_volume=volume, wall_compliance=0.0, polytropic_exponent=n, units=0, **kw)


def chamber_plant(supply_gauge=150e3, volume=5e-6, n=1.0, valve=INSTANT, numerics=None, **chamber):
    """A plant whose closing chamber is rigid and decoupled from the finger (no bending units)."""
    env = Environment(supply_pressure=101325.0 + supply_gauge)
    params = GripperParams(env=env, close_chamber=rigid_chamber(volume, n, **chamber),
                           inlet=valve, exhaust=valve)
    return GripperPlant(params, numerics or Numerics(step=1e-5))


def run(plant, commands, t_end, h):
    """Step the plant to t_end with macro step h, applying {t: {input: value}} at those times."""
    t, out = 0.0, []
    n = round(t_end / h)
    for i in range(n):
        t = i * h
        for name, value in commands.get(round(t / h), {}).items():
            plant.set_input(name, value)
        plant.do_step(t, h)
        out.append((t + h, plant.x.copy()))
    return out


def with_valve(valve, **kw):
    return replace(valve, **kw)


DEMO_COMMANDS = {0.1: {"inlet_valve_cmd": 1.0}, 0.3: {"inlet_valve_cmd": 0.0, "exhaust_valve_cmd": 1.0},
                 0.4: {"exhaust_valve_cmd": 0.0}}     # scenes/pneumatic_snap.toml's schedule


def demo_trace(method="esdirk3", t_end=0.6, h=5e-4):
    """The demo's plant alone under its schedule, stepped at h: (states, outputs, events, statistics), the states
    and the outputs (every output, in GripperPlant.OUTPUTS order) one row per communication point after t = 0."""
    import numpy as np

    plant = GripperPlant(numerics=Numerics(method=method, rtol=1e-6, step=5e-3 if method == "esdirk3" else h))
    names = list(plant.OUTPUTS)
    states, outputs = [], []

    def record(plant):
        states.append(plant.x.copy())
        outputs.append([float(v) for v in plant.get_outputs(names)])
    step_demo_schedule(plant, t_end, h, record)
    return np.array(states), np.array(outputs), plant.events, plant.statistics()


def step_demo_schedule(plant, t_end, h, after_each):
    """Step ``plant`` from 0 to ``t_end`` at h (s) under the demo's schedule, calling ``after_each(plant)`` after
    every step."""
    at = {round(t / h): cmds for t, cmds in DEMO_COMMANDS.items()}
    for i in range(round(t_end / h)):
        for name, value in at.get(i, {}).items():
            plant.set_input(name, value)
        plant.do_step(i * h, h)
        after_each(plant)
