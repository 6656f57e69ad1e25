# The exported FMUs, checked by fmpy: its model-description validation, then three runs in
# fmpy against a harness run's logs (read with the official MCAP reader):
#  - the controller FMU on the logged measurements: its commands against the logged ones;
#  - the controller FMU in a loop with the plant FMU: the commands of the closed loop;
#  - the plant FMU driven by the logged commands: its angles against the emulator's truth.
# Prints one JSON object of what it found; the Rust test judges it.
#
# argv: controller.mcap plant.mcap controller.fmu plant.fmu gains.json
import json, math, sys
from fmpy import read_model_description, extract, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Discard, fmi2Terminated, fmi2LastSuccessfulTime
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

controller_log, plant_log, controller_fmu, plant_fmu, gains_json = sys.argv[1:6]
gains = json.loads(gains_json)

# The spec's encoder (4096 counts a revolution) and amplifier (gain 1, +-10 V).
RAD_PER_COUNT = 2 * math.pi / 4096
SATURATION_V = 10.0
PERIOD_S = 0.001


def messages(path, topic):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [m for _, _, _, m in reader.iter_decoded_messages(topics=[topic])]


cycles = messages(controller_log, "/controller/cycle")
truth = {}
for t in messages(plant_log, "/plant/truth"):
    # The record at each SYNC (safety events log more; the first at a cycle is its SYNC's).
    truth.setdefault(t.cycle, t)
zero = list(truth[0].theta_rad)


class Fmu:
    """One instance, FMI 2.0 or 3.0, initialised with `parameters`."""

    def __init__(self, path, parameters=None, guid=None):
        self.md = read_model_description(path)
        self.fmi3 = self.md.fmiVersion.startswith("3")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        cls = FMU3Slave if self.fmi3 else FMU2Slave
        self.fmu = cls(
            guid=guid or self.md.guid,
            unzipDirectory=extract(path),
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName="check",
        )
        self.fmu.instantiate()
        self.initialise(parameters)

    def initialise(self, parameters):
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self.set([name], [value])
        self.fmu.exitInitializationMode()

    def reset(self, parameters):
        """Back to its instantiated state, and initialised again."""
        self.fmu.reset()
        self.initialise(parameters)

    def set(self, names, values):
        vrs = [self.vr[n] for n in names]
        (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal)(vrs, list(values))

    def get(self, names):
        vrs = [self.vr[n] for n in names]
        return list((self.fmu.getFloat64 if self.fmi3 else self.fmu.getReal)(vrs))

    def step(self, t, h):
        """The step; whether the FMU asked to end the simulation (FMI 3.0's terminate flag,
        FMI 2.0's Discard with fmi2Terminated) and, if so, its last successful time."""
        try:
            r = self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except FMICallException as e:
            if self.fmi3 or e.status != fmi2Discard:
                raise
            if not self.fmu.getBooleanStatus(fmi2Terminated):
                raise
            return True, self.fmu.getRealStatus(fmi2LastSuccessfulTime)
        if self.fmi3 and r[1]:
            return True, r[3]
        return False, None

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def saturate(u):
    return [max(-SATURATION_V, min(SATURATION_V, v)) for v in u]


out = {
    "problems": {p: validate_fmu(p) for p in (controller_fmu, plant_fmu)},
    "cycles": len(cycles),
}
md = read_model_description(controller_fmu)
out["controller_variables"] = {v.name: v.causality for v in md.modelVariables}
out["controller_step"] = float(md.defaultExperiment.stepSize)
out["controller_fixed_step"] = not md.coSimulation.canHandleVariableCommunicationStepSize
md = read_model_description(plant_fmu)
out["plant_variables"] = {v.name: v.causality for v in md.modelVariables}

# 1. On the logged measurements; then, after a reset, the same again.
def replay(c):
    commands = []
    for k, cy in enumerate(cycles):
        c.set(["theta1", "theta2"], [zero[j] + cy.counts[j] * RAD_PER_COUNT for j in range(2)])
        c.step(k * PERIOD_S, PERIOD_S)
        commands.append(c.get(["u1", "u2"]))
    return commands


c = Fmu(controller_fmu, gains)
replayed = replay(c)
c.reset(gains)
out["replay_after_reset_equal"] = replay(c) == replayed
c.free()
logged = [list(cy.u) for cy in cycles]
out["replay_first_mismatch"] = next(
    (k for k, (a, b) in enumerate(zip(replayed, logged)) if a != b), None
)

# 2. The controller in a loop with the plant, in fmpy: the controller first at each instant,
# the plant then over the period with the command of the same instant (as the DAQ holds it
# from the SYNC on).
c = Fmu(controller_fmu, gains)
p = Fmu(plant_fmu)
looped = []
for k in range(len(cycles)):
    t = k * PERIOD_S
    c.set(["theta1", "theta2"], p.get(["theta1", "theta2"]))
    c.step(t, PERIOD_S)
    u = c.get(["u1", "u2"])
    looped.append(u)
    p.set(["u1", "u2"], saturate(u))
    p.step(t, PERIOD_S)
c.free()
p.free()
out["loop_first_mismatch"] = next(
    (k for k, (a, b) in enumerate(zip(looped, logged)) if a != b), None
)
out["loop_max_abs_u"] = max(abs(v) for u in looped for v in u)

# 3. The plant on the logged commands: its angles at each SYNC against the emulator's truth.
p = Fmu(plant_fmu)
worst = 0.0
compared = 0
for k, cy in enumerate(cycles):
    p.set(["u1", "u2"], saturate(cy.u))
    p.step(k * PERIOD_S, PERIOD_S)
    if k + 1 in truth:
        theta = p.get(["theta1", "theta2"])
        worst = max(worst, max(abs(theta[j] - truth[k + 1].theta_rad[j]) for j in range(2)))
        compared += 1
p.free()
out["plant_compared"] = compared
out["plant_max_theta_error"] = worst

# 4. What a master doing it wrong is told: a step of two periods; a token not the FMU's.
c = Fmu(controller_fmu)
try:
    c.step(0.0, 2 * PERIOD_S)
    out["double_step"] = "accepted"
except Exception as e:
    out["double_step"] = "refused: " + str(e)
try:
    Fmu(controller_fmu, guid="{00000000-0000-0000-0000-000000000000}")
    out["wrong_token"] = "accepted"
except Exception as e:
    out["wrong_token"] = "refused: " + str(e)

# 5. A measurement beyond the joint's range: the controller's guard stops it, and the FMU asks
# the master to end the simulation, at 0 V.
c = Fmu(controller_fmu)
out["guard"] = None
for k in range(5):
    c.set(["theta1", "theta2"], [zero[0] + 3.0, zero[1]])
    ended, at = c.step(k * PERIOD_S, PERIOD_S)
    if ended:
        out["guard"] = {"step": k, "last_successful_time": at}
        break
out["guard_u"] = c.get(["u1", "u2"])
# A reset instance is a fresh one: no stop left over.
c.reset(None)
c.set(["theta1", "theta2"], zero)
out["after_reset_ended"] = c.step(0.0, PERIOD_S)[0]
if not c.fmi3:
    out["after_reset_ended"] |= bool(c.fmu.getBooleanStatus(fmi2Terminated))
# The same through fmpy's own master (simulate_fmu), which must end the run without an error.
result = simulate_fmu(
    controller_fmu,
    stop_time=0.01,
    start_values={"theta1": zero[0] + 3.0},
    output=["u1", "u2"],
)
out["master_guard"] = {
    "end": float(result["time"][-1]),
    "u": [float(result["u1"][-1]), float(result["u2"][-1])],
}
sys.stdout.flush()
print("RESULT " + json.dumps(out))
