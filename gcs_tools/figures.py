"""``ftc figures --out DIR [--which 4|5|all]``: the report's chapter-4 and chapter-5 figures,
regenerated as PNGs (matplotlib, Agg) from in-process flights of the sim + autopilot cores.

Chapter 4 (ETH vehicle, hover at 10 m, lambda = 0.5 on rotor 1, the fault injected into the
simulator 2 s into the plotted window):
  fig4_1_no_ftc.png      FTC_EN=0: Euler angles and total thrust (the nominal controller, with
                         its altitude loop, keeps flying; the report's model had no altitude loop)
  fig4_2_ftc.png         FTC on: Euler angles and total thrust
  fig4_3_rotor_speeds.png FTC on: rotor speeds w1..w4
Chapter 5 (complete loss of rotor 1 at 2 s, per spinning controller: the report's MPC alone =
FTC_STRATEGY 0 with FTC_SPINUP 0, the report's PI attempt = FTC_STRATEGY 1, and this project's
default, the planned spin-up handing over to the MPC = FTC_SPINUP 1): fig5_1 rotor speeds, fig5_2
Euler angles, fig5_3 body rates over the first 0.6 s after the fault, fig5_4 inputs (thrust and
torques of the commanded rotor speeds, E @ w_cmd^2),
files ``fig5_N_mpc.png`` / ``fig5_N_pi.png`` / ``fig5_N_planned.png``.

Detection: by default the autopilot's own detector decides (``detector="fdi"``); titles name
the controller that was actually in charge at the end. ``detector="oracle"`` emulates the
report's assumption ("fault detection ... assumed to give a certain time delay"): detection is
switched off and the fault is handed to the FTC 40 ms after onset. Times: simulated seconds.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from ftc_common.rotation import quat_to_euler
from ftc_common.vehicle import effectiveness_matrix

if TYPE_CHECKING:  # the cores are imported where flown: `ftc` builds its parser from this module
    from gcs_tools.inprocess import FlightLog, InProcessPair

Array = npt.NDArray[np.float64]
NAN = math.nan
ORACLE_DELAY_S = 0.04


@dataclass(frozen=True)
class Flight:
    """One plotted flight: time [s] from the start of the window, the fault at ``t_fault_s``."""

    title: str
    t_s: Array
    t_fault_s: float
    euler_deg: Array  # (N, 3) roll, pitch, yaw (yaw unwrapped)
    rates_rad_s: Array  # (N, 3) p, q, r body FRD
    rotor_speed_rad_s: Array  # (N, 4) delivered (truth)
    thrust_n: Array  # (N,) delivered total thrust from the rotor speeds
    thrust_sp_n: Array
    torque_sp_n_m: Array  # (N, 3)
    wrench_cmd: Array  # (N, 4) [T N, tau_x, tau_y, tau_z N m] of the commanded rotor speeds
    alt_m: Array
    controller: str
    crashed: bool


def fly(
    lam: float,
    rotor: int = 1,
    params: dict[str, float] | None = None,
    detector: str = "fdi",
    seed: int = 1,
    before_s: float = 2.0,
    after_s: float = 6.0,
) -> Flight:
    """Hover at 10 m (ETH), inject ``lam`` (0 = OFF) on ``rotor`` (1-based) into the simulator."""
    if detector not in ("fdi", "oracle"):
        raise ValueError(f"detector must be 'fdi' or 'oracle', got {detector!r}")
    p = {"SYS_FAILURE_EN": 1.0, **(params or {})}
    if detector == "oracle":
        p["FD_MOT_EN"] = 0.0
    from gcs_tools.inprocess import InProcessPair

    pair = InProcessPair("eth", seed=seed, params=p)
    if not pair.arm_and_takeoff(10.0):
        raise RuntimeError("takeoff failed")
    pair.run_for(1.0)
    lg = pair.log
    assert lg is not None
    k0 = len(lg.t_s)
    pair.run_for(before_s)
    t_on = pair.t_s
    pair.sim.inject(101, 4 if lam > 0.0 else 1, rotor, NAN, lam)
    if detector == "oracle":
        pair.run_for(ORACLE_DELAY_S)
        _oracle_switch(pair, rotor - 1, lam)
    pair.run_until(lambda: pair.sim.crashed, after_s - (pair.t_s - t_on))
    return _flight(lg, k0, t_on, pair, lam, rotor, detector)


def _oracle_switch(pair: InProcessPair, i: int, lam: float) -> None:
    """Hand the known fault to the FTC as the detector would (report: detection = a delay)."""
    ap = pair.ap
    eff = [1.0] * pair.vehicle.n_rotors
    eff[i] = lam
    ap.effectiveness = tuple(eff)
    ap.failed = tuple(k == i for k in range(pair.vehicle.n_rotors))
    if int(pair.params.get("FTC_EN")) != 1:
        return
    if lam < float(pair.params.get("FTC_SPIN_LAM")):
        ap._switch_to_spin()  # noqa: SLF001 - the same hand-over the detector triggers
    else:
        ap.controller = "ftc_partial"


def _flight(lg: FlightLog, k0: int, t_on: float, pair: InProcessPair, lam: float, rotor: int, det: str) -> Flight:
    t = np.array(lg.t_s[k0:]) - lg.t_s[k0]
    eul = np.degrees(np.array([quat_to_euler(np.array(q)) for q in lg.quat_true[k0:]]))
    eul[:, 2] = np.degrees(np.unwrap(np.radians(eul[:, 2])))
    w = np.array(lg.rotor_speed[k0:])
    E = effectiveness_matrix(pair.vehicle)
    thrust = (E @ (w**2).T)[0]
    wrench_cmd = (E @ (np.array(lg.speed_cmd[k0:]) ** 2).T).T
    ctrl = lg.controller[-1]
    kind = f"lambda {lam:g}" if lam > 0 else "complete loss"
    title = f"rotor {rotor} {kind}; controller at end: {ctrl}; detection: {det}"
    if pair.sim.crashed:
        title += "; CRASHED"
    return Flight(
        title,
        t,
        t_on - lg.t_s[k0],
        eul,
        np.array(lg.omega_true[k0:]),
        w,
        thrust,
        np.array(lg.thrust_sp[k0:]),
        np.array(lg.torque_sp[k0:]),
        wrench_cmd,
        -np.array(lg.pos_true[k0:])[:, 2],
        ctrl,
        pair.sim.crashed,
    )


def _save(fig: object, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]


def _mark(ax: object, f: Flight) -> None:
    ax.axvline(f.t_fault_s, color="k", ls=":", lw=0.8)  # type: ignore[attr-defined]
    ax.grid(True, alpha=0.3)  # type: ignore[attr-defined]


def _euler_thrust(f: Flight, path: Path, heading: str) -> None:
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(5, 1, figsize=(7, 9), sharex=True)
    for k, name in enumerate(("roll φ [deg]", "pitch θ [deg]", "yaw ψ [deg]")):
        axs[k].plot(f.t_s, f.euler_deg[:, k])
        axs[k].set_ylabel(name)
    axs[3].plot(f.t_s, f.thrust_n, label="delivered")
    axs[3].plot(f.t_s, f.thrust_sp_n, "--", label="set-point")
    axs[3].set_ylabel("T [N]")
    axs[3].legend(loc="best", fontsize=8)
    axs[4].plot(f.t_s, f.alt_m)
    axs[4].set_ylabel("altitude [m]")
    axs[4].set_xlabel("Time [s]")
    for ax in axs:
        _mark(ax, f)
    fig.suptitle(f"{heading}\n{f.title}", fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def _rotor_speeds(f: Flight, path: Path, heading: str) -> None:
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
    for k in range(4):
        axs[k].plot(f.t_s, f.rotor_speed_rad_s[:, k])
        axs[k].set_ylabel(f"ω{k + 1} [rad/s]")
        _mark(axs[k], f)
    axs[3].set_xlabel("Time [s]")
    fig.suptitle(f"{heading}\n{f.title}", fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def _rates(f: Flight, path: Path, heading: str, window_s: float = 0.6) -> None:
    import matplotlib.pyplot as plt

    m = (f.t_s >= f.t_fault_s) & (f.t_s <= f.t_fault_s + window_s)
    fig, axs = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for k, name in enumerate(("p [rad/s]", "q [rad/s]", "r [rad/s]")):
        axs[k].plot(f.t_s[m] - f.t_fault_s, f.rates_rad_s[m, k])
        axs[k].set_ylabel(name)
        axs[k].grid(True, alpha=0.3)
    axs[2].set_xlabel("Time after the fault [s]")
    fig.suptitle(f"{heading}\n{f.title}", fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def _inputs(f: Flight, path: Path, heading: str) -> None:
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
    for k, name in enumerate(("τx [N m]", "τy [N m]", "τz [N m]")):
        axs[k].plot(f.t_s, f.wrench_cmd[:, k + 1])
        axs[k].set_ylabel(name)
    axs[3].plot(f.t_s, f.wrench_cmd[:, 0])
    axs[3].set_ylabel("T [N]")
    axs[3].set_xlabel("Time [s]")
    for ax in axs:
        _mark(ax, f)
    fig.suptitle(f"{heading}\n{f.title}", fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def chapter4(out: Path, detector: str = "fdi", seed: int = 1) -> list[Path]:
    """Figs. 4.1-4.3; returns the files written."""
    no_ftc = fly(0.5, 1, {"FTC_EN": 0.0}, detector, seed)
    ftc = fly(0.5, 1, {}, detector, seed)
    files = [out / "fig4_1_no_ftc.png", out / "fig4_2_ftc.png", out / "fig4_3_rotor_speeds.png"]
    _euler_thrust(
        no_ftc,
        files[0],
        "Fig. 4.1: lambda 0.5 on rotor 1 WITHOUT FTC (FTC_EN=0; nominal cascade incl. its altitude loop)",
    )
    _euler_thrust(ftc, files[1], "Fig. 4.2: lambda 0.5 on rotor 1 with FTC (reallocation, yaw sacrificed)")
    _rotor_speeds(ftc, files[2], "Fig. 4.3: rotor speeds, lambda 0.5 on rotor 1 with FTC")
    return files


def chapter5(out: Path, detector: str = "fdi", seed: int = 1) -> list[Path]:
    """Figs. 5.1-5.4 for the MPC, the PI attempt and the planned spin-up; returns the files written."""
    files: list[Path] = []
    runs = (
        ("mpc", {"FTC_STRATEGY": 0.0, "FTC_SPINUP": 0.0}, "MPC (spinning, relaxed hover)"),
        ("pi", {"FTC_STRATEGY": 1.0}, "PI attempt (report 4.2)"),
        ("planned", {"FTC_STRATEGY": 0.0, "FTC_SPINUP": 1.0}, "planned spin-up, then MPC"),
    )
    for tag, params, label in runs:
        f = fly(0.0, 1, params, detector, seed)
        names = [out / f"fig5_{k}_{tag}.png" for k in (1, 2, 3, 4)]
        _rotor_speeds(f, names[0], f"Fig. 5.1: rotor speeds, rotor 1 lost, {label}")
        _euler_thrust(f, names[1], f"Fig. 5.2: Euler angles, rotor 1 lost, {label}")
        _rates(f, names[2], f"Fig. 5.3: body rates, first 0.6 s after the loss, {label}")
        _inputs(f, names[3], f"Fig. 5.4: inputs (thrust/torques of the commanded rotor speeds), {label}")
        files.extend(names)
    return files


def make_figures(out: Path, which: str = "all", detector: str = "fdi", seed: int = 1) -> list[Path]:
    """Write the figures of chapter ``which`` ("4", "5" or "all") into ``out``."""
    if which not in ("4", "5", "all"):
        raise ValueError(f"--which must be 4, 5 or all, got {which!r}")
    import matplotlib

    matplotlib.use("Agg")
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    if which in ("4", "all"):
        files += chapter4(out, detector, seed)
    if which in ("5", "all"):
        files += chapter5(out, detector, seed)
    return files


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``ftc figures``."""
    p.add_argument("--out", required=True, help="output directory for the PNGs")
    p.add_argument("--which", choices=("4", "5", "all"), default="all", help="report chapter (default all)")
    p.add_argument(
        "--detector",
        choices=("fdi", "oracle"),
        default="fdi",
        help="fdi: the autopilot's detector; oracle: hand the fault to the FTC after 40 ms (report)",
    )
    p.add_argument("--seed", type=int, default=1)


def run(args: argparse.Namespace) -> int:
    """Entry for the CLI: print the files written."""
    try:
        files = make_figures(Path(args.out), args.which, args.detector, args.seed)
    except (OSError, RuntimeError, ValueError) as exc:
        print(f"ftc figures: {exc}")
        return 2
    for f in files:
        print(f)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="ftc figures", description=__doc__)
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
