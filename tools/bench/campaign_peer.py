#!/usr/bin/env python3
"""The peer of `hil bench --only campaign`: the same Monte-Carlo runs of case 3, simulated the
way a control engineer would in numpy, every run a column of the same arrays.

Each run: two SRV02 axes (the spec's first-order model, the exact step of each 0.1 ms sub-step
with the Coulomb band frozen over it, ±10 V amplifier, 4096-count encoders), the controller at
1 kHz on the counts (the model-based observer at 25 Hz on the nominal model, the law, its ±10 V
limit), case 3's reference through the pantograph's inverse kinematics and Jacobian, and the
0.2 V pulse scaled by the run's draw; half the runs HSF-SMC, half SMC (Table 1 gains), the plant
drawn as campaigns/monte-carlo-case3.toml draws it. The reference is the same for every run, so
it is computed once for all of them, as numpy lets one. Prints one JSON line: runs, cycles,
wall and CPU seconds, and the RMS joint errors' means (a check that the runs did converge).

    campaign_peer.py RUNS [--seconds S]
"""
import json
import sys
import time

import numpy as np

INCH = 0.0254
L = 5 * INCH
D = 2 * L
H = 1e-3
SUB = 10
KM, TM = 1.53, 0.0254
RES = 2 * np.pi / 4096
ULIM = 10.0


def reference(t):
    """Case 2/3's desired joint angles, speeds and accelerations at times t (vectors)."""
    w = np.pi
    x = (np.sin(w * t) + 0.5 * np.sin(w * t / 2) + 5) * INCH
    y = (np.sin(w * t - w / 2) + 0.5 * np.sin(w * t / 2 - w / 2) + 5) * INCH
    dx = (w * np.cos(w * t) + 0.25 * w * np.cos(w * t / 2)) * INCH
    dy = (w * np.cos(w * t - w / 2) + 0.25 * w * np.cos(w * t / 2 - w / 2)) * INCH

    def ik(x, y):
        r1, r2 = np.hypot(x, y), np.hypot(x - D, y)
        return (np.arctan2(y, x) + np.arccos(r1 / (2 * L)),
                np.arctan2(y, x - D) + np.arccos(r2 / (2 * L)))

    th1, th2 = ik(x, y)
    # Speeds and accelerations by central differences of the IK at the control period's
    # scale (the Rust reference differentiates analytically; the cost here is per time
    # step, not per run).
    e = 1e-5
    p1, p2 = ik(x + dx * e, y + dy * e)
    m1, m2 = ik(x - dx * e, y - dy * e)
    v1, v2 = (p1 - m1) / (2 * e), (p2 - m2) / (2 * e)
    a1, a2 = np.gradient(v1, t), np.gradient(v2, t)
    return np.stack([th1, th2]), np.stack([v1, v2]), np.stack([a1, a2])


def main():
    runs = int(sys.argv[1])
    seconds = 10.0
    if "--seconds" in sys.argv:
        seconds = float(sys.argv[sys.argv.index("--seconds") + 1])
    wall0, cpu0 = time.perf_counter(), time.process_time()
    n = int(round(seconds / H))
    t = np.arange(n) * H
    th_d, v_d, a_d = reference(t)
    start = th_d[:, :1].copy()  # the encoders read zero at the start pose IK(5, 5) in
    x0, y0 = 5 * INCH, 5 * INCH
    pose = np.array([np.arctan2(y0, x0) + np.arccos(np.hypot(x0, y0) / (2 * L)),
                     np.arctan2(y0, x0 - D) + np.arccos(np.hypot(x0 - D, y0) / (2 * L))])
    rng = np.random.default_rng(1)
    samples = (runs + 1) // 2
    km = np.clip(rng.normal(1.53, 0.15, samples), 1.0, 2.1)
    tm = np.exp(rng.uniform(np.log(0.02), np.log(0.05), samples))
    uc = rng.uniform(0.0, 0.3, samples)
    pulse = rng.uniform(0.0, 1.0, samples)
    # Two laws per sample: HSF-SMC in the first half of the columns, SMC in the second.
    km, tm, uc, pulse = (np.concatenate([v, v])[:runs] for v in (km, tm, uc, pulse))
    hsf = np.arange(runs) < samples
    k, lam, c1 = 14.0, 14.0, 6.5
    # The plant's exact sub-step per run; the observer's on the nominal model.
    hs = H / SUB
    a_p = np.exp(-hs / tm)
    phi12_p, g0_p, g1_p = tm * (1 - a_p), km * (hs - tm * (1 - a_p)), km * (1 - a_p)
    a_o = np.exp(-H / TM)
    phi12_o, g0_o, g1_o = TM * (1 - a_o), KM * (H - TM * (1 - a_o)), KM * (1 - a_o)
    z = np.exp(-2 * np.pi * 25.0 * H)
    l1 = 1 - z * z / a_o
    l2 = (1 - l1 + a_o - 2 * z) / phi12_o
    theta = np.repeat(pose[:, None], runs, axis=1)  # [axis, run]
    omega = np.zeros((2, runs))
    xh, wh = np.zeros((2, runs)), np.zeros((2, runs))
    u = np.zeros((2, runs))
    sq = np.zeros((2, runs))
    for i in range(n):
        counts = np.floor((theta - pose[:, None]) / RES + 0.5)
        th_m = counts * RES
        # The observer: predict with last command, correct with the measured angle.
        if i == 0:
            xh, wh = th_m.copy(), np.zeros_like(th_m)
        else:
            pth = xh + phi12_o * wh + g0_o * u
            pw = a_o * wh + g1_o * u
            r = th_m - pth
            xh, wh = pth + l1 * r, pw + l2 * r
        e = (th_d[:, i:i + 1] - start) - xh
        ed = v_d[:, i:i + 1] - wh
        s = ed + lam * e
        ueq = (TM / KM) * (a_d[:, i:i + 1] + wh / TM + lam * ed)
        a_s = np.abs(s)
        q = np.where(hsf, c1 * k * a_s ** (1 / np.cosh(a_s)) * np.sign(s), k * np.sign(s))
        u = np.clip(ueq + (TM / KM) * q, -ULIM, ULIM)
        sq += e * e
        d = np.where((t[i] >= 4.0) & (t[i] < 4.1), 0.2 * pulse, 0.0)
        for _ in range(SUB):
            v = np.clip(u, -ULIM, ULIM) + d - uc * np.sign(omega)
            theta = theta + phi12_p * omega + g0_p * v
            omega = a_p * omega + g1_p * v
    rms = np.sqrt(sq / n)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    print(json.dumps({
        "runs": runs,
        "cycles": runs * n,
        "wall_s": wall,
        "cpu_s": cpu,
        "rms_rad_mean": [float(rms[0].mean()), float(rms[1].mean())],
    }))


if __name__ == "__main__":
    main()
