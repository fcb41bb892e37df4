"""Free-running mode (``--lockstep off``): the pure parts of the simulator's wall-clock stepping.

In free-running mode the simulator steps on the wall clock (times ``--speed``) and never waits
for the autopilot. Frame k is sent at ``wall0 + k * period / speed``; the autopilot's
HIL_ACTUATOR_CONTROLS for it must arrive before frame k + 1 is due. :class:`EscHold` decides
which command drives the motors for each frame (an ESC holds its last input) and counts:

* ``on_time``: the command for the frame arrived within its frame;
* ``missing``: it had not arrived by the end of the frame: the newest command received so far
  stays on the motors (before any command: rotors off, disarmed);
* ``late``: a command for an earlier frame arrived (after its frame ended). It is the newest
  input the ESC has, so it drives the motors from then on if nothing newer came.
* ``signal_lost``: the newest command is older than ``signal_loss_us`` of simulated time (the
  autopilot died or stalled): the ESCs stop the rotors, as an ESC that loses its input signal
  does (a model assumption, :data:`ESC_SIGNAL_LOSS_US`), and the vehicle falls; a new command
  drives them again.

:class:`PaceMonitor` watches the simulator's own pace: a frame sent more than one frame period
after it was due is an overrun (the machine did not keep ``--speed``); it reports the overrun
rate (and the commands missed) over windows of wall time so that the server can say so.
"""

from __future__ import annotations

from dataclasses import dataclass

from ftc_common.messages import ActuatorCommand

ESC_SIGNAL_LOSS_US = 500_000  # simulated us without a new command after which the ESCs stop the rotors


@dataclass
class FreeRunStats:
    """Counters of a free-running run (the simulator's summary, ``free_running``)."""

    frames: int = 0  # frames stepped
    on_time: int = 0  # commands that arrived within their frame
    late: int = 0  # commands that arrived after their frame ended
    missing: int = 0  # frames stepped with the held (previous) command
    future: int = 0  # commands stamped with a frame not sent yet (ignored)
    overruns: int = 0  # frames sent more than one frame period after they were due
    rebases: int = 0  # times the pacing reference was moved (fell behind by more than max_lag_s)
    signal_lost: int = 0  # frames stepped with the rotors stopped: no command for signal_loss_us
    slip_s: float = 0.0  # wall time given up by the rebases [s]
    wall_s: float = 0.0  # wall time of the free run [s]
    sim_s: float = 0.0  # simulated time of the free run [s]

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second over the run."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def overrun_rate(self) -> float:
        return self.overruns / self.frames if self.frames else 0.0


class EscHold:
    """Which command drives the motors in each frame (see the module docstring)."""

    def __init__(self, n_rotors: int, stats: FreeRunStats, signal_loss_us: int = ESC_SIGNAL_LOSS_US) -> None:
        self.stats = stats
        self.signal_loss_us = signal_loss_us
        self._off = ActuatorCommand(-1, (0.0,) * n_rotors, False)
        self.held = self._off
        self._awaited_us = -1
        self._current: ActuatorCommand | None = None
        self._open = False

    def start_frame(self, time_us: int) -> None:
        """Frame ``time_us`` has been sent: its command is awaited."""
        self._awaited_us = int(time_us)
        self._current = None
        self._open = True

    @property
    def answered(self) -> bool:
        """The command for the open frame has arrived."""
        return self._current is not None

    def receive(self, cmd: ActuatorCommand) -> None:
        """A HIL_ACTUATOR_CONTROLS arrived."""
        t = cmd.time_us
        if t > self._awaited_us:
            self.stats.future += 1
            return
        if t == self._awaited_us and self._open and self._current is None:
            self._current = cmd
            self.stats.on_time += 1
        else:
            self.stats.late += 1  # for a frame already stepped (or a duplicate)
        if t > self.held.time_us:
            self.held = cmd

    @property
    def signal_lost(self) -> bool:
        """The held command is older than ``signal_loss_us`` at the open frame (none ever came: no)."""
        return self.held.time_us >= 0 and self._awaited_us - self.held.time_us > self.signal_loss_us

    def finish_frame(self) -> ActuatorCommand:
        """The frame ends: the command to step it with (its own, or the one held; rotors off
        once the signal is lost)."""
        self._open = False
        self.stats.frames += 1
        if self._current is None:
            self.stats.missing += 1
        if self.signal_lost:
            self.stats.signal_lost += 1
            return self._off
        return self.held


@dataclass(frozen=True)
class PaceReport:
    """One window of the simulator's pace."""

    wall_s: float  # length of the window [s]
    frames: int
    overruns: int
    missing: int
    real_time_factor: float  # simulated seconds per wall second in the window

    @property
    def overrun_rate(self) -> float:
        return self.overruns / self.frames if self.frames else 0.0

    @property
    def missing_rate(self) -> float:
        return self.missing / self.frames if self.frames else 0.0


class PaceMonitor:
    """Overruns and missed commands per window of ``window_s`` wall seconds (the first window
    ``first_window_s``, so that a speed the machine cannot keep is said early; times passed in)."""

    def __init__(self, window_s: float = 5.0, first_window_s: float = 1.0) -> None:
        self.window_s = first_window_s
        self._next_window_s = window_s
        self._start: float | None = None
        self._frames = 0
        self._over = 0
        self._missing = 0
        self._sim_s = 0.0

    def frame(self, wall_s: float, overrun: bool, missing: bool, frame_s: float) -> PaceReport | None:
        """Account one stepped frame (``frame_s`` simulated seconds) at wall time ``wall_s``;
        returns the report of a window that this frame closed."""
        if self._start is None:
            self._start = wall_s
        self._frames += 1
        self._over += overrun
        self._missing += missing
        self._sim_s += frame_s
        span = wall_s - self._start
        if span < self.window_s:
            return None
        rep = PaceReport(span, self._frames, self._over, self._missing, self._sim_s / span if span > 0 else 0.0)
        self.window_s = self._next_window_s
        self._start, self._frames, self._over, self._missing, self._sim_s = wall_s, 0, 0, 0, 0.0
        return rep


OVERRUN_WARN_RATE = 0.05  # say so when more than 5 % of a window's frames overran
MISSING_WARN_RATE = 0.05  # ... or missed their command


def pace_warning(rep: PaceReport, speed: float) -> str | None:
    """The line to log for a window in which the simulator (or the autopilot) did not keep up."""
    parts = []
    if rep.overrun_rate > OVERRUN_WARN_RATE:
        parts.append(
            f"cannot keep --speed {speed:g}: {100.0 * rep.overrun_rate:.1f} % of the frames of the last "
            f"{rep.wall_s:.1f} s were sent more than one frame late (real-time factor {rep.real_time_factor:.2f})"
        )
    if rep.missing_rate > MISSING_WARN_RATE:
        parts.append(
            f"{100.0 * rep.missing_rate:.1f} % of the frames of the last {rep.wall_s:.1f} s had no command "
            "by their end (previous command held)"
        )
    return "; ".join(parts) if parts else None
