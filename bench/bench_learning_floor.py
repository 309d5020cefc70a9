"""Where the learned observer's peak yaw comes from (``--repeat N --learn``, perturbed plant).

Runs, per move and seed, the ``observer`` strategy ``--repeat`` times with learning between
runs (as ``simulate --repeat N --learn``: the mock's machine in this process, lockstep, a return
move between runs) and ``independent`` repeated without learning, and prints per case:

* ``ind``: independent's smallest peak yaw over its repetitions (the strictest baseline);
* the observer's peak yaw per repetition;
* for the last repetition: the true yaw at the first cycle of the move (``y0``: what the
  machine already has when the move starts, before any strategy acts) and the peak after the
  first ``--start-cycles`` cycles (``move``: the in-move residual);
* the ratio ``ind / peak`` of the last repetition (target: 10x).

Between the learned repetitions the Y joint stiffnesses are identified from an excitation
dwell at the move's start, as ``_repetitions`` does (:mod:`hdrive_hil.loop.joint_excitation`);
``--no-joint-ident`` leaves it out.  After the table, the identified stiffnesses against the
perturbed plant's truth (which the fit never sees) at each case's last identification.

``--oracle-joints`` is a diagnostic, not a controller: after each identification it hands the
controller the perturbed plant's true joint stiffnesses (emulator truth a real machine does
not have), which shows how much of the in-move residual the joint stiffnesses alone set.
``--settle-cycles`` changes the zero-current cycles the loop spends after enabling (default 3,
``LoopOptions.settle_cycles``), which shows that ``y0`` is the cogging's creep while the
drives carry no current.

    python bench/bench_learning_floor.py [--moves y_x0 x_only] [--seeds 0 1 2] [--oracle-joints]
        [--no-joint-ident]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from hdrive_hil.control.joint_ident import KEYS, JointFit
from hdrive_hil.control.learning import identify
from hdrive_hil.control.moves import STANDARD_MOVES_DIR, load_move
from hdrive_hil.control.registry import make_strategy
from hdrive_hil.link.hostlink import HostLink
from hdrive_hil.loop.joint_excitation import JointExcitation
from hdrive_hil.loop.machines import open_machine
from hdrive_hil.loop.runner import HOLD_CYCLES, LoopOptions, RunResult, run_move
from hdrive_hil.loop.session import SETTLE_S, return_plan
from hdrive_hil.model.params import HDriveParams, load_params
from hdrive_hil.protocol import load_protocol
from hdrive_hil.protocol.timing import cycle_time_s

MOVES = ("diagonal", "x_during_y", "x_only", "y_x0", "y_x50", "y_x90")
#: (move, seed, repetition, fit, true plant) of every joint identification, for the summary.
JOINT_FITS: list[tuple[str, int, int, JointFit, HDriveParams]] = []


def _series(
    move: str,
    strategy_name: str,
    *,
    perturb: float,
    seed: int,
    repeat: int,
    learn: bool,
    oracle_joints: bool,
    joints: bool,
    settle_cycles: int,
    hold_cycles: int,
) -> list[RunResult]:
    """``repeat`` runs of ``move`` on one perturbed machine, learning between them if asked."""
    proto = load_protocol()
    dt = cycle_time_s(proto, "Setpoint", "bench")
    nominal = load_params(None)
    truth = nominal.perturbed(perturb, seed)
    plan = load_move(STANDARD_MOVES_DIR / f"{move}.toml", nominal).plan(dt, settle_s=SETTLE_S)
    strategy = make_strategy(strategy_name)
    options = LoopOptions(lockstep=True, settle_cycles=settle_cycles, hold_cycles=hold_cycles)
    start = (float(plan.pos_m[0, 0]), float(plan.pos_m[2, 0]))
    model: HDriveParams = nominal
    out: list[RunResult] = []
    with (
        open_machine("mock", perturb=perturb, seed=seed, start_m=start) as machine,
        HostLink.open(machine.interface, machine.channel, proto=proto) as link,
    ):
        back = return_plan(plan, dt)
        excitation = JointExcitation(plan)
        for rep in range(repeat):
            if rep:
                if learn:
                    model = identify([r.rows for r in out], nominal, dt).params
                    strategy.use_identified_model()
                if not run_move(link, strategy, back, model, options).completed:
                    break
                if learn and joints:
                    if not excitation.run(link, strategy, model, options).completed:
                        break
                    fit = excitation.fit(model, dt)
                    model = fit.params
                    JOINT_FITS.append((move, seed, rep, fit, truth))
                if learn and oracle_joints:
                    model = dataclasses.replace(
                        model, joint_y1=truth.joint_y1, joint_y2=truth.joint_y2
                    )
            out.append(run_move(link, strategy, plan, model, options))
            if not out[-1].completed:
                break
    return out


def _yaw_urad(result: RunResult) -> np.ndarray:
    return np.asarray(result.rows.truth[: result.rows.n, 3]) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--moves", nargs="+", default=list(MOVES), choices=MOVES)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--perturb", type=float, default=0.1)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--start-cycles", type=int, default=50)
    ap.add_argument("--settle-cycles", type=int, default=3)
    ap.add_argument("--hold-cycles", type=int, default=HOLD_CYCLES)
    ap.add_argument("--oracle-joints", action="store_true")
    ap.add_argument("--no-joint-ident", action="store_true",
                    help="learn without the joint-stiffness excitation")  # fmt: skip
    args = ap.parse_args()
    common = {
        "perturb": args.perturb,
        "repeat": args.repeat,
        "settle_cycles": args.settle_cycles,
        "hold_cycles": args.hold_cycles,
    }
    oracle = ", ORACLE joints" if args.oracle_joints else ""
    print(f"peak true yaw, urad (perturb {args.perturb}, {args.repeat} repetitions, settle "
          f"{args.settle_cycles} cycles, hold {args.hold_cycles} cycles{oracle})")  # fmt: skip
    print(f"{'move':11s} {'seed':>4s} {'ind':>6s} | observer per repetition | "
          f"{'y0':>5s} {'move':>5s} {'ratio':>6s}")  # fmt: skip
    for seed in args.seeds:
        for move in args.moves:
            ind = _series(move, "independent", seed=seed, learn=False, oracle_joints=False,
                          joints=False, **common)  # fmt: skip
            obs = _series(move, "observer", seed=seed, learn=True,
                          oracle_joints=args.oracle_joints, joints=not args.no_joint_ident,
                          **common)  # fmt: skip
            ind_peak = min(float(np.max(np.abs(_yaw_urad(r)))) for r in ind)
            peaks = [float(np.max(np.abs(_yaw_urad(r)))) for r in obs]
            last = _yaw_urad(obs[-1])
            in_move = float(np.max(np.abs(last[args.start_cycles :])))
            print(
                f"{move:11s} {seed:4d} {ind_peak:6.1f} | "
                + " ".join(f"{p:5.1f}" for p in peaks)
                + f" | {last[0]:5.1f} {in_move:5.1f} {ind_peak / peaks[-1]:5.1f}x",
                flush=True,
            )
    _print_joint_fits()


def _print_joint_fits() -> None:
    """The identified Y joint stiffnesses against the perturbed plant's truth (emulator truth:
    the fit never sees it), per case at the last identification."""
    last: dict[tuple[str, int], tuple[int, JointFit, HDriveParams]] = {}
    for move, seed, rep, fit, truth in JOINT_FITS:
        last[(move, seed)] = (rep, fit, truth)
    if not last:
        return
    print("joint k_y identified / true - 1, %, at the last identification (nominal in brackets)")
    nom = load_params(None)
    for (move, seed), (_rep, fit, truth) in last.items():
        cells = []
        for key, joint in zip(KEYS, ("joint_y1", "joint_y2"), strict=True):
            true_k = getattr(truth, joint).k_y_n_per_m
            nom_k = getattr(nom, joint).k_y_n_per_m
            cells.append(f"{(fit.values[key] / true_k - 1) * 100:+6.2f} "
                         f"({(nom_k / true_k - 1) * 100:+5.1f})")  # fmt: skip
        status = "accepted" if fit.rejected is None else f"REJECTED: {fit.rejected}"
        print(f"{move:11s} {seed:4d}  y1 {cells[0]}  y2 {cells[1]}  cond {fit.condition:4.1f} "
              f"residual {fit.residual:.3f} {status}")  # fmt: skip


if __name__ == "__main__":
    main()
