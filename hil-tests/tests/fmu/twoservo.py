"""Two SRV02 servos as an FMI 2.0 co-simulation FMU, written for the tests from the equations
of pantograph-model.md, section 1, not from the harness's code: each servo is
Omega/U = Km/(Tm s + 1) with theta' = omega, stepped exactly with its input held over each
communication step (zero-order hold). Built at test time by `pythonfmu build`.

Parameters km, tm (both servos), and fail_after_s: when positive, a step past that time
raises, as a model that breaks down mid-run does.
"""

import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class TwoServo(Fmi2Slave):
    author = "pantograph-hil tests"
    description = "Two first-order servos, exact zero-order hold"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.km = 1.53
        self.tm = 0.0254
        self.fail_after_s = 0.0
        self.u1 = self.u2 = 0.0
        self.theta1 = self.theta2 = 0.0
        self.omega1 = self.omega2 = 0.0
        for name in ("km", "tm", "fail_after_s"):
            self.register_variable(
                Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
            )
        for name in ("u1", "u2"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("theta1", "theta2", "omega1", "omega2"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def _servo(self, theta, omega, u, h):
        a = math.exp(-h / self.tm)
        theta += self.tm * (1 - a) * omega + self.km * (h - self.tm * (1 - a)) * u
        omega = a * omega + self.km * (1 - a) * u
        return theta, omega

    def do_step(self, current_time, step_size):
        if 0 < self.fail_after_s < current_time:
            raise ValueError(f"the model broke down at t = {current_time:.3f} s")
        self.theta1, self.omega1 = self._servo(self.theta1, self.omega1, self.u1, step_size)
        self.theta2, self.omega2 = self._servo(self.theta2, self.omega2, self.u2, step_size)
        return True
