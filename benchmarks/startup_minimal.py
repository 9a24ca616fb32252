"""The floor of ``ehakit simulate -c pid -s fast-light`` as a whole process (start-up bench).

The same closed loop written as one small numba script, the way a user would write it by
hand: the PID law and the ESMO monitor inline, the truth plant's compiled RK4 step
(``ehakit.plant.hold``), encoder quantisation, driver, 10 000 samples, the indexes printed.
It imports only the rig's numbers (``ehakit.params``) and the plant module, and loads one
cached compiled function. ``benchmarks/startup.py`` times it against the ``ehakit`` command;
this script prints the same Me, mu, sigma as the command (checked there).
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from ehakit.model import f1, f2, g2, pack_model
from ehakit.params.presets import load_rig
from ehakit.params.rig import ModelParams
from ehakit.plant import THETA, drive, hold, initial_state, pack_plant

KP, KI, KD, TF = 2.25e3, 1.25e2, 11.5, 2e-3  # the paper's PID (gains read rad -> rad/s)
OMEGA, ETA, EPS = 120.0, 2.0, 8e-3  # the ESMO monitor's defaults


@numba.njit(cache=True)
def loop(p, m, x, ref, n, ts, substeps, counts, u_lim):
    """PID on the quantised angle with the ESMO run beside it (as ``simulate`` does);
    returns the log of e1 = theta - r, u, u_drive."""
    log = np.empty((n, 3))
    integral, dfilt, eprev, started = 0.0, 0.0, 0.0, False
    q = 2.0 * math.pi / counts
    x1, x2, x3, xe = math.floor(x[THETA] / q + 0.5) * q, 0.0, 0.0, 0.0
    for k in range(n):
        t = k * ts
        arg = ref[1] * t + ref[2]
        r = ref[0] * math.sin(arg) + ref[3]
        y = math.floor(x[THETA] / q + 0.5) * q
        v = ETA * math.tanh((y - x1) / EPS)
        e = r - y
        if not started:
            eprev, started = e, True
        dfilt += ts / (TF + ts) * ((e - eprev) / ts - dfilt)
        eprev = e
        u = KP * e + integral + KD * dfilt
        if not ((u > u_lim and e > 0.0) or (u < -u_lim and e < 0.0)):
            integral += KI * e * ts
        u = min(max(u, -u_lim), u_lim)
        # The ESMO monitor: one forward-Euler step of eq. (10), y and u held.
        x1, x2, x3, xe = (
            x1 + ts * (x2 + v),
            x2 + ts * (x3 + f1(m, x2) + 3.0 * OMEGA * v),
            x3 + ts * (f2(m, y, x2, x3) + g2(m, y) * u + xe + 3.0 * OMEGA * OMEGA * v),
            xe + ts * OMEGA**3 * v,
        )
        u_drive = drive(x, u, p)
        log[k, 0], log[k, 1], log[k, 2] = x[THETA] - r, u, u_drive
        hold(x, u_drive, p, ts / substeps, substeps)
    return log


def main() -> None:
    rig = load_rig()  # the default rig, as `ehakit simulate` without --rig
    ts, substeps = rig.timing.sample_time, int(rig.timing.substeps)
    plant = dataclasses.replace(rig.plant, mass=1.0)  # fast-light: 1 kg, 10 s, last 2 s
    amp, phase, offset = math.radians(20.0), -math.pi / 2, math.radians(25.0)
    ref = np.array([amp, 2 * math.pi * 0.5, phase, offset])
    x = initial_state(plant, offset + amp * math.sin(phase))
    n, window = 10_000, 2_000
    log = loop(pack_plant(plant), pack_model(ModelParams()), x, ref, n, ts, substeps,
               rig.sensor.counts_per_rev, rig.plant.pump_speed_max)  # fmt: skip
    e = np.abs(np.degrees(log[n - window :, 0]))
    mu = e.mean()
    print(f"Me {e.max():.3f} deg, mu {mu:.3f} deg, sigma {np.sqrt(((e - mu) ** 2).mean()):.3f} deg")


if __name__ == "__main__":
    main()
