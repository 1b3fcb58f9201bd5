"""Simulate a run with known truth and write it to an .npz file — or, with --out NAME.mcap, as a
polecal log holding the bytes the devices would have sent at their simulated arrival times.

One physically consistent world (DESIGN.md §6): the vehicle trajectory of a scenario
(deck: hand rotations of the sensor cluster then crane swings; dive: descent, lawn-mower
legs with 180° turns, pitch/roll/heave oscillation; flex: a dive with strong pole
vibration; lawnmower: a dive with yaw-only attitude), a flexing pole, and from them the
GX3, PHINS and ADV samples with noise, biases, clocks and host arrival times, together with
the truth and the answer key (true mount, biases, time offsets). The --flex-* options give the
pole other worlds: its vibration's RMS and frequency, a broadband or narrowband spectrum, a
second bending mode, torsion about the pole axis (fusion.sim.flex). Read the file back with
fusion.sim.load_npz; a .mcap log is read by every offline command like a recorded dive.
"""

from __future__ import annotations

import argparse

from polecal.commands.options import non_negative_float, non_negative_int, positive_float

HELP = "simulate a dive or a deck calibration with known truth (writes .npz, or an .mcap log)"

SCENARIO_CHOICES = ("deck", "dive", "flex", "lawnmower", "static")  # fusion.sim.SCENARIOS (not imported: start-up)
FLEX_WORLD_NAMES = ("resonant", "broadband", "narrowband", "two-mode", "torsion")
"""Names of :data:`fusion.sim.FLEX_WORLDS` (listed here so that --help imports no numpy)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", choices=SCENARIO_CHOICES, default="dive",
                        help="motion preset (default dive)")
    parser.add_argument("--duration", type=positive_float, default=600.0, metavar="S",
                        help="simulated time in seconds (default 600)")
    parser.add_argument("--seed", type=non_negative_int, default=0, metavar="N",
                        help="random seed (default 0)")
    parser.add_argument("--out", required=True, metavar="PATH",
                        help="output file: .npz (truth and samples) or .mcap (a raw-channel polecal log)")
    parser.add_argument("--phins-protocol", choices=("nmea", "stdbin", "both"), default="nmea",
                        help="for an .mcap log: what the PHINS port carries (default nmea)")
    parser.add_argument("--config", metavar="CFG",
                        help="geometry/sensor config TOML (default: packaged defaults)")
    parser.add_argument("--gx3-rate", type=positive_float, metavar="HZ",
                        help="GX3 sample rate (default: config microstrain.sample_rate_hz)")
    parser.add_argument("--phins-rate", type=positive_float, metavar="HZ",
                        help="PHINS output rate (default: config phins.rate_hz)")
    flex = parser.add_argument_group("pole flex (default: the scenario's)")
    flex.add_argument("--flex-world", choices=tuple(FLEX_WORLD_NAMES), metavar="NAME",
                      help=f"a flexing-pole world: {', '.join(FLEX_WORLD_NAMES)} (the options below override it)")
    flex.add_argument("--flex-rms", type=non_negative_float, metavar="DEG",
                      help="RMS tilt of the pole's random vibration (first bending mode), degrees")
    flex.add_argument("--flex-freq", type=positive_float, metavar="HZ", help="first bending mode's frequency")
    flex.add_argument("--flex-spectrum", choices=("resonant", "broadband", "narrowband"),
                      help="spectrum of the random vibration's forcing")
    flex.add_argument("--flex-mode2", type=non_negative_float, metavar="HZ",
                      help="second bending mode's frequency (with --flex-mode2-rms)")
    flex.add_argument("--flex-mode2-rms", type=non_negative_float, metavar="DEG",
                      help="second bending mode's RMS tilt, degrees")
    flex.add_argument("--flex-torsion", type=non_negative_float, metavar="RATIO",
                      help="torsion about the pole axis, RMS as a fraction of --flex-rms (e.g. 0.1)")


def flex_overrides(args: argparse.Namespace) -> dict:
    """Simulation parameters of the pole-flex options (:data:`fusion.sim.FLEX_WORLDS`, then each option)."""
    import math

    from fusion.sim import FLEX_WORLDS

    out = dict(FLEX_WORLDS[args.flex_world]) if args.flex_world else {}
    for option, name, scale in (("flex_rms", "flex_random_rms_rad", math.pi / 180.0),
                                ("flex_freq", "flex_freq_hz", 1.0), ("flex_spectrum", "flex_spectrum", None),
                                ("flex_mode2", "flex_mode2_freq_hz", 1.0),
                                ("flex_mode2_rms", "flex_mode2_rms_rad", math.pi / 180.0),
                                ("flex_torsion", "flex_torsion_ratio", 1.0)):
        value = getattr(args, option)
        if value is not None:
            out[name] = value if scale is None else value * scale
    return out


def run(args: argparse.Namespace) -> int:
    import math
    import time
    from pathlib import Path

    from polecal.outputs import OutputError, StagedOutputs

    out = Path(args.out)
    if out.is_dir():
        raise OutputError(f"--out {args.out}: is a folder; give a file name (e.g. {out / 'sim.npz'} or "
                          f"{out / 'sim.mcap'})")
    as_log = out.suffix == ".mcap"
    if not as_log and out.suffix != ".npz":
        out = out.with_name(out.name + ".npz")  # what numpy's savez does
    if as_log and out.exists():
        raise OutputError(f"--out {args.out}: exists; a log is never overwritten, remove it or choose another name")
    outputs = StagedOutputs(inputs=[args.config])
    staged = outputs.add(out, "--out")

    import numpy as np

    from calib.config import load_config
    from fusion.sim import simulate
    from polecal.progress import Progress

    config = load_config(args.config)
    overrides = {}
    if args.gx3_rate is not None:
        overrides["gx3_rate_hz"] = args.gx3_rate
    if args.phins_rate is not None:
        overrides["phins_rate_hz"] = args.phins_rate
    overrides.update(flex_overrides(args))
    start = time.perf_counter()
    with Progress(f"simulate {args.scenario}") as bar, outputs:
        bar.phase(f"simulate {args.scenario}: {args.duration:g} s of truth and sensor samples")
        result = simulate(args.scenario, args.duration, args.seed, config=config, **overrides)
        if as_log:
            from calib.config import to_dict
            from polecal.sim_log import write_sim_log

            bar.phase(f"simulate {args.scenario}: writing {args.out}", fraction=0.0)
            outputs.write(staged, lambda p: write_sim_log(result, p, phins_protocol=args.phins_protocol,
                                                          config={**to_dict(config), "source": config.source},
                                                          progress=bar.update))
        else:
            bar.phase(f"simulate {args.scenario}: writing {args.out}")
            outputs.write(staged, result.save_npz)
    path = out
    p, d = result.params, result.derived
    elapsed = time.perf_counter() - start
    print(f"{args.scenario}: {p.duration_s:g} s, seed {p.seed} -> {path} ({elapsed:.1f} s)")
    print(f"  samples: gx3 {len(result.gx3)} @ {p.gx3_rate_hz:g} Hz, phins {len(result.phins)} @ "
          f"{p.phins_rate_hz:g} Hz, adv {len(result.adv)} @ {p.adv_rate_hz:g} Hz")
    print(f"  truth: mount {d['mount_error_deg']:.3f}° from the configured mount, gyro turn-on bias "
          f"{np.array2string(np.asarray(p.gyro_bias_radps), precision=6)} rad/s, "
          f"flex tilt {math.degrees(d['flex_tilt_rms_rad']):.3f}° RMS")
    if str(path).endswith(".mcap"):  # both streams are stamped on arrival: τ is the PHINS output latency
        print(f"  truth for align fine on this log: time offset τ = {p.phins_latency_s * 1e3:.3f} ms, ± the clock "
              f"discipline's error of under a millisecond (add it to GX3 log times to get PHINS log times: the PHINS "
              f"output latency, the same at every epoch), clock skew 0 ppm")
    print(f"  inside the GX3 (its timer; a log's clock discipline absorbs both): sample valid "
          f"{p.gx3_time_offset_s * 1e3:.2f} ms after its timer reading, timer rate {p.gx3_drift_ppm:+.1f} ppm")
    return 0
