"""Truth simulator: a 5-hour ``dive`` at 100 Hz in < 30 s with < 2 GB peak memory (issue 2 §4).

The simulation runs in a fresh subprocess so that its peak resident set size (``ru_maxrss``,
interpreter and imports included) is its own. The baseline, in this process, is a naive
per-sample Python loop doing a *subset* of the same work — the vehicle attitude from
oscillating Euler angles, the exact flex-resonator recursion with two substeps per sample,
the Microstrain attitude composition, gyro projection and lever-arm specific force, and the
GX3 white/Gauss–Markov/random-walk noise on six channels (no truth table, PHINS, ADV or
host times) — over a short span, scaled to samples per second.
"""

from __future__ import annotations

import cmath
import json
import math
import random
import subprocess
import sys
import time

from bench.common import Result

CHILD = """
import json, resource, sys, time
from fusion.sim import simulate
duration = float(sys.argv[1])
start, cpu = time.perf_counter(), time.process_time()
result = simulate("dive", duration, seed=1)
wall, cpu = time.perf_counter() - start, time.process_time() - cpu
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "samples": len(result.gx3),
                  "rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))
"""


def _simulate_in_child(duration_s: float) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(duration_s)], check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _rotate_inv(q, v):
    w, x, y, z = q
    p = _qmul(_qmul((w, -x, -y, -z), (0.0, *v)), q)
    return p[1:]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _naive_samples_per_s(span_s: float = 20.0, rate_hz: float = 100.0) -> float:
    """Samples per second of the naive per-sample loop (module docstring)."""
    rng = random.Random(1)
    h, sub = 1.0 / rate_hz, 2
    wn, zeta = 2.0 * math.pi * 3.0, 0.05
    lam = complex(-zeta * wn, wn * math.sqrt(1.0 - zeta**2))
    decay, dt = cmath.exp(lam * h / sub), h / sub
    c1 = (cmath.exp(lam * dt) - 1.0 - lam * dt) / lam**2 / dt
    c0 = (cmath.exp(lam * dt) - 1.0) / lam - c1
    eta, u_prev = [0j, 0j, 0j], [0.0, 0.0, 0.0]
    phi = math.exp(-h / 100.0)
    gm, walk = [0.0] * 6, [0.0] * 6
    mount = (0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5))
    lever = (1.958, 0.408, 0.731)
    out = []
    n = int(span_s * rate_hz)
    start = time.perf_counter()
    for k in range(n):
        t = k * h
        roll, pitch = 0.035 * math.sin(0.5 * t), 0.035 * math.sin(0.3 * t + 1.0)
        heading = 0.01 * math.sin(0.8 * t)
        cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
        ch, sh = math.cos(heading / 2), math.sin(heading / 2)
        q_bw = (cr * cp * ch + sr * sp * sh, sr * cp * ch - cr * sp * sh, cr * sp * ch + sr * cp * sh,
                cr * cp * sh - sr * sp * ch)
        omega_b = (0.0175 * math.cos(0.5 * t), 0.0105 * math.cos(0.3 * t + 1.0), 0.008 * math.cos(0.8 * t))
        for _ in range(sub):
            for i in range(3):
                u = rng.gauss(0.0, 1.0)
                eta[i] = decay * eta[i] + c0 * u_prev[i] + c1 * u
                u_prev[i] = u
        tilt = [e.imag / lam.imag for e in eta]
        rate = [e.real + zeta * wn * th for e, th in zip(eta, tilt, strict=True)]
        angle = math.sqrt(sum(x * x for x in tilt)) or 1e-300
        s = math.sin(angle / 2) / angle
        q_flex = (math.cos(angle / 2), tilt[0] * s, tilt[1] * s, tilt[2] * s)
        q_mu_b = _qmul(q_flex, (mount[0], -mount[1], -mount[2], -mount[3]))
        gyro = _rotate_inv(q_mu_b, [omega_b[i] + rate[i] for i in range(3)])
        q_mu_w = _qmul(q_bw, q_mu_b)
        alpha_b = (-0.00875 * math.sin(0.5 * t), -0.00315 * math.sin(0.3 * t + 1.0),
                   -0.0064 * math.sin(0.8 * t))
        centripetal = _cross(omega_b, _cross(omega_b, lever))
        tangential = _cross(alpha_b, lever)
        accel_b = [tangential[i] + centripetal[i] for i in range(3)]
        accel_w = _qmul(_qmul(q_bw, (0.0, *accel_b)), (q_bw[0], -q_bw[1], -q_bw[2], -q_bw[3]))[1:]
        force = _rotate_inv(q_mu_w, (accel_w[0], accel_w[1], accel_w[2] - 9.80665))
        sample = []
        for i in range(6):
            gm[i] = phi * gm[i] + rng.gauss(0.0, 1e-5)
            walk[i] += rng.gauss(0.0, 1e-6)
            sample.append((gyro[i] if i < 3 else force[i - 3]) + gm[i] + walk[i] + rng.gauss(0.0, 5e-3))
        out.append(sample)
    return n / (time.perf_counter() - start)


def run(quick: bool = False) -> list[Result]:
    duration = 1800.0 if quick else 18_000.0
    child = _simulate_in_child(duration)
    baseline = _naive_samples_per_s()
    label = f"{duration / 3600:g} h dive @ 100 Hz"
    return [
        Result(f"sim {label}: GX3 samples generated", child["samples"] / child["wall_s"], "samples/s",
               baseline=baseline, target="5 h in < 30 s",
               note=f"baseline: naive per-sample loop of part of the work; {child['samples']:,} samples"),
        Result(f"sim {label}: wall time", child["wall_s"], "s", target="< 30 s for 5 h",
               note=f"CPU {child['cpu_s']:.1f} s on 2 threads"),
        Result(f"sim {label}: peak RSS (subprocess)", child["rss_bytes"] / 2**20, "MB", target="< 2048 MB"),
    ]
