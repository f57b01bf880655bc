"""The master's cost over the bare plant step, measured side by side in one run.

For the pneumatic snap scenario (inlet valve opens at 0.1 s, 150 kPa supply) and two communication steps, times

  bare plant      GripperPlant stepped by hand: set_input, do_step, read three outputs
  master + py     the same plant as a PythonBlock under the master, with a sampled command block and the recorder
  bare FMU        GripperPlant.fmu stepped by hand through fmpy's FMU2Slave (setReal, doStep, getReal)
  master + FMU    the FMU as an FmuBlock under the master, same diagram

and prints master/bare ratios (target: at most 1.3). The variants run interleaved, best of --repeat, so a load
change on the machine hits all of them alike.

    python benchmarks/master_overhead.py [--stop 0.2] [--repeat 3]
"""

import argparse
import tempfile
import time

from cosim.blocks import FmuBlock, PythonBlock
from cosim.fmu import build_fmu
from cosim.master import Diagram, Master, MasterSettings
from plant_models.gripper import GripperPlant

T_OPEN = 0.1
RECORD = ("chamber_pressure", "finger_gap", "finger_closed")


def command(t):
    return 1.0 if t >= T_OPEN - 1e-12 else 0.0


class Schedule:
    INPUTS = ()
    OUTPUTS = ("inlet", "closed")

    def __init__(self):
        self.t = 0.0

    def set_input(self, name, value):
        raise KeyError(name)

    def output(self, name):
        return command(self.t) if name == "inlet" else 0.0

    def do_step(self, t, h):
        self.t = t


def bare_plant(h, stop):
    plant = GripperPlant()
    rows = []
    for n in range(round(stop / h)):
        t = n * h
        plant.set_input("inlet_valve_cmd", command(t))
        plant.do_step(t, h)
        rows.append([plant.output(name) for name in RECORD])
    return rows


def bare_fmu(fmu, h, stop):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    with tempfile.TemporaryDirectory(prefix="hcm-fmu-") as unzipdir:
        extract(str(fmu), unzipdir)
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier)
        s.instantiate(loggingOn=False)
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        reals, booleans = [vr["chamber_pressure"], vr["finger_gap"]], [vr["finger_closed"]]
        rows = []
        for n in range(round(stop / h)):
            t = n * h
            s.setReal([vr["inlet_valve_cmd"]], [command(t)])
            s.doStep(t, h)
            rows.append(s.getReal(reals) + s.getBoolean(booleans))
        s.terminate()
        s.freeInstance()                  # fmpy's freeInstance also unloads the library
    return rows


def in_master(plant_block, h, stop):
    d = Diagram()
    d.add(PythonBlock("cmd", Schedule(), sample_time=h))
    d.add(plant_block)
    d.connect("cmd.inlet", "plant.inlet_valve_cmd")
    for port in ("exhaust_valve_cmd", "release_inlet_valve_cmd", "release_exhaust_valve_cmd"):
        d.connect("cmd.closed", f"plant.{port}")
    settings = MasterSettings(step=h, stop_time=stop, record=tuple(f"plant.{n}" for n in RECORD))
    return Master(d, settings).run()


def timed(fn, *args):
    start = time.process_time()
    fn(*args)
    return time.process_time() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=0.2, help="simulated time per run, s")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="hcm-overhead-") as out:   # its own folder, removed however it ends
        fmu = build_fmu(out)
        print(f"snap scenario to {args.stop} s; CPU time, best of {args.repeat}, variants interleaved\n")
        print(f"{'comm. step':>10} {'bare plant':>11} {'master+py':>10} {'ratio':>6} {'bare FMU':>9} {'master+FMU':>11}"
              f" {'ratio':>6} {'FMU/plant':>10}")
        for h in (1e-3, 1e-4):
            best = {}
            for _ in range(args.repeat):
                runs = {
                    "plant": lambda: bare_plant(h, args.stop),
                    "py": lambda: in_master(PythonBlock("plant", GripperPlant()), h, args.stop),
                    "fmu": lambda: bare_fmu(fmu, h, args.stop),
                    "mfmu": lambda: in_master(FmuBlock("plant", fmu, input_defaults={"supply_on": 1.0}), h, args.stop),
                }
                for key, fn in runs.items():
                    best[key] = min(best.get(key, float("inf")), timed(fn))
            steps = round(args.stop / h)
            per = {k: v / steps * 1e6 for k, v in best.items()}
            print(f"{h * 1e3:>8.2f}ms {per['plant']:>9.1f}us {per['py']:>8.1f}us {best['py'] / best['plant']:>6.3f} "
                  f"{per['fmu']:>7.1f}us {per['mfmu']:>9.1f}us {best['mfmu'] / best['fmu']:>6.3f} "
                  f"{best['mfmu'] / best['plant']:>10.3f}")
        print("\nratio: master over the bare step of the same plant (target <= 1.3); "
              "FMU/plant: master + FMU over the bare in-process plant")


if __name__ == "__main__":
    main()
