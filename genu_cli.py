"""The ``genu`` command line: one entry point, lazy subcommands.

Contract for every subcommand: on bad input, exit code 2 and one sentence on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence

EXIT_USAGE = 2


class UsageError(Exception):
    """Bad input from the user: reported as one sentence, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: {message.rstrip('.')}.\n")
        raise SystemExit(EXIT_USAGE)


def _finite(label: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"{label} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise UsageError(f"{label} must be a finite number, got {text!r}")
    return v


def _numbers(labels: Sequence[str], values: Sequence[str]) -> list[float]:
    if len(values) != len(labels):
        raise UsageError(f"expected {len(labels)} numbers ({' '.join(labels)}), got {len(values)}")
    return [_finite(k, v) for k, v in zip(labels, values, strict=True)]


def _json_float(v: float) -> float | None:
    return v if math.isfinite(v) else None


POSE_LABELS = ("XM", "ZM", "THETA", "PSI")
LENGTH_LABELS = ("Q13", "Q23", "Q33", "Q42")


def cmd_pose(args: argparse.Namespace) -> int:
    from controlcore.kinematics import check_pose, evaluate_pose, limit_violations

    y = _numbers(POSE_LABELS, args.values)
    try:
        check_pose(y)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    ind = evaluate_pose(y)
    violations = limit_violations(y)
    pair = [ind.pair[0] + 1, ind.pair[1] + 1]
    if args.json:
        out = {
            "y": y,
            "q": ind.q.tolist(),
            "omega_deg": [_json_float(v) for v in ind.omega_deg.tolist()],
            "omega_min_deg": ind.omega_min_deg,
            "pair": pair,
            "det_jd": ind.det_jd,
            "within_limits": not violations,
            "violations": violations,
        }
        print(json.dumps(out))
        return 0
    labels = ("12", "13", "14", "23", "24", "34")
    print(f"pose       xm {y[0]:.6f} m   zm {y[1]:.6f} m   theta {y[2]:.6f} rad   psi {y[3]:.6f} rad")
    names = ("q13", "q23", "q33", "q42")
    print("lengths    " + "   ".join(f"{n} {v:.6f} m" for n, v in zip(names, ind.q, strict=True)))
    print("Omega_ij   " + "   ".join(f"{k} {v:7.3f}" for k, v in zip(labels, ind.omega_deg, strict=True)) + "  deg")
    print(f"Omega_min  {ind.omega_min_deg:.3f} deg, limbs {pair[0]} and {pair[1]}")
    print(f"det J_D    {ind.det_jd:+.6f}")
    if violations:
        print("limits     OUTSIDE: " + "; ".join(violations))
    else:
        print("limits     within actuator and joint limits")
    return 0


def cmd_fk(args: argparse.Namespace) -> int:
    from controlcore.kinematics import LAB_START_POSE, FKError, forward_kinematics

    q = _numbers(LENGTH_LABELS, args.values)
    if any(v <= 0.0 for v in q):
        raise UsageError("actuator lengths must be positive, in m")
    guess = _numbers(POSE_LABELS, args.guess) if args.guess is not None else list(LAB_START_POSE)
    try:
        res = forward_kinematics(q, guess)
    except FKError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps({"y": res.y.tolist(), "iterations": res.iterations, "det_jd": res.det_jd}))
        return 0
    y = res.y
    print(f"pose       xm {y[0]:.9f} m   zm {y[1]:.9f} m   theta {y[2]:.9f} rad   psi {y[3]:.9f} rad")
    print(f"iterations {res.iterations}")
    print(f"det J_D    {res.det_jd:+.6f}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from controlcore.demo import run_demo
    from controlcore.profiles import TableError, demo_profile, read_table
    from controlcore.tracking import validate_profile
    from drivers.sim.driver import SimRobot
    from drivers.sim.patient import PatientSpec

    if not (args.speed >= 0.0 and math.isfinite(args.speed)):
        raise UsageError("--speed must be a non-negative number (0 runs as fast as possible)")
    if args.duration is not None and not (args.duration > 0.0 and math.isfinite(args.duration)):
        raise UsageError("--duration must be a positive number of seconds")
    try:
        profile = read_table(args.profile) if args.profile else demo_profile()
    except TableError as exc:
        raise UsageError(str(exc)) from None
    name = args.profile or "the lab's T1 exercise (ref_cart_TRR15_CF1_VS1)"
    if args.duration is not None:
        profile = profile[: max(1, round(args.duration / 0.01))]
    try:
        validate_profile(profile)
    except ValueError as exc:
        raise UsageError(f"the profile's {exc}") from None
    robot = SimRobot(profile[0], PatientSpec.relaxed_leg(), seed=args.seed)
    return run_demo(robot, robot.advance, profile, name, speed=args.speed)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="genu", description="genu: knee-rehabilitation robot control core and clinic service")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("pose", help="kinematics and singularity indices at a pose")
    p.add_argument("values", nargs="*", metavar="XM ZM THETA PSI", help="pose in m, m, rad, rad")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object")
    p.set_defaults(func=cmd_pose)

    p = sub.add_parser("fk", help="forward kinematics: pose from the four actuator lengths")
    p.add_argument("values", nargs="*", metavar="Q13 Q23 Q33 Q42", help="lengths in m")
    p.add_argument("--guess", nargs=4, metavar=("XM", "ZM", "THETA", "PSI"), help="initial pose (m, m, rad, rad)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object")
    p.set_defaults(func=cmd_fk)

    p = sub.add_parser("demo", help="the simulated robot running an exercise, printing live indices")
    p.add_argument("--profile", help="position table (lab text format or CSV); default: the lab's T1")
    p.add_argument("--speed", type=float, default=1.0, help="times real time; 0 = as fast as possible")
    p.add_argument("--duration", type=float, help="stop after this many seconds of exercise")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sensors' noise")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except UsageError as exc:
        sys.stderr.write(f"genu {args.command}: {exc}.\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
