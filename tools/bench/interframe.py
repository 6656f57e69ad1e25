#!/usr/bin/env python3
"""Inter-frame timing error of a playback: each recorded interval between consecutive frames
against the same interval in the original candump log. Prints median, p99 and max in us."""
import sys


def frames(path):
    out = []
    with open(path) as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 3:
                out.append((float(parts[0].strip("()")), parts[2].upper()))
    return out


orig, rec = frames(sys.argv[1]), frames(sys.argv[2])
if [p for _, p in rec[: len(orig)]] != [p for _, p in orig[: len(rec)]]:
    print("recorded frames differ from the original (order or content)")
    sys.exit(1)
n = min(len(orig), len(rec))
errs = sorted(abs((rec[i][0] - rec[i - 1][0]) - (orig[i][0] - orig[i - 1][0])) * 1e6 for i in range(1, n))
pick = lambda q: errs[min(len(errs) - 1, int(round(q * (len(errs) - 1))))]
print(f"{n} of {len(orig)} frames, inter-frame error median {pick(0.5):.1f} us, p99 {pick(0.99):.1f} us, max {errs[-1]:.1f} us")
