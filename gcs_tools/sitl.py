"""``ftc sitl``: start the simulator and the autopilot as two processes and supervise them.

``SitlProcesses`` starts ``python -m sim`` and ``python -m autopilot`` (``sys.executable``),
forwards their output line by line with a ``[sim]`` / ``[autopilot]`` prefix (or to files), and
stops both cleanly: SIGTERM (or SIGINT) to each, wait, then SIGKILL. Tests and ``ftc demo`` use it
as a context manager.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, TextIO

from ftc_common.px4 import API_PORT, GCS_PORT, SIM_PORT


@dataclass(frozen=True)
class SitlConfig:
    """What to start. ``speed`` 1 = real time, 0 = as fast as possible; ports are UDP."""

    vehicle: str = "eth"
    speed: float = 1.0
    seed: int | None = None
    gcs_port: int = GCS_PORT
    api_port: int = API_PORT
    sim_port: int = SIM_PORT
    tlog: str | None = None
    log_dir: str | None = None  # the autopilot's ULog folder (None: its default ./logs; "": none)
    params: str | None = None
    faults: tuple[str, ...] = ()
    gps: str | None = None
    lockstep: bool = True  # False: the simulator runs free of the autopilot (--lockstep off)
    signing_key: str | None = None  # MAVLink 2 signing key file for the autopilot
    extra_env: dict[str, str] = field(default_factory=dict)
    sim_args: tuple[str, ...] = ()  # extra `python -m sim` options (e.g. --summary-out, --gust)
    autopilot_args: tuple[str, ...] = ()  # extra `python -m autopilot` options (e.g. --set NAME=V)

    def sim_argv(self) -> list[str]:
        argv = [sys.executable, "-m", "sim", "--vehicle", self.vehicle, "--port", str(self.sim_port)]
        argv += ["--speed", f"{self.speed:g}"]
        if not self.lockstep:
            argv += ["--lockstep", "off"]
        if self.seed is not None:
            argv += ["--seed", str(self.seed)]
        for f in self.faults:
            argv += ["--fault", f]
        if self.gps is not None:
            argv += ["--gps", self.gps]
        return argv + list(self.sim_args)

    def autopilot_argv(self) -> list[str]:
        argv = [sys.executable, "-m", "autopilot", "--vehicle", self.vehicle]
        argv += ["--sim-port", str(self.sim_port), "--gcs-port", str(self.gcs_port)]
        argv += ["--api-port", str(self.api_port), "--speed", f"{self.speed:g}"]
        if self.tlog is not None:
            argv += ["--tlog", self.tlog]
        if self.log_dir is not None:
            argv += ["--log-dir", self.log_dir]
        if self.params is not None:
            argv += ["--params", self.params]
        if self.signing_key is not None:
            argv += ["--signing-key", self.signing_key]
        return argv + list(self.autopilot_args)


def describe_exit(returncode: int | None) -> str:
    """A process exit status in words: "exit code 3", "killed by SIGKILL", "running"."""
    if returncode is None:
        return "running"
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit code {returncode}"


@dataclass(frozen=True)
class ProcessExit:
    """Which process ended first and how."""

    name: str
    returncode: int

    @property
    def text(self) -> str:
        return f"{self.name} stopped ({describe_exit(self.returncode)})"


def _pump(stream: IO[str], prefix: str, out: TextIO) -> None:
    for line in stream:
        try:
            out.write(f"{prefix}{line}" if line.endswith("\n") else f"{prefix}{line}\n")
            out.flush()
        except (ValueError, OSError):  # output closed: keep draining so the child never blocks
            pass
    stream.close()


class SitlProcesses:
    """The simulator + autopilot pair as child processes.

    Output goes to ``output`` with a name prefix (default: this process's stdout) or, when
    ``log_dir`` is given, to ``log_dir/sim.log`` and ``log_dir/autopilot.log``.
    """

    def __init__(
        self,
        config: SitlConfig,
        output: TextIO | None = None,
        log_dir: str | Path | None = None,
        cwd: str | Path | None = None,
    ) -> None:
        self.config = config
        self.output = output
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.cwd = cwd
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self._threads: list[threading.Thread] = []
        self._files: list[IO[str]] = []

    def start(self) -> None:
        """Start the simulator, then the autopilot (which connects to it)."""
        try:
            self._start()
        except BaseException:
            self.stop(grace_s=1.0)
            raise

    def _start(self) -> None:
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        env.update(self.config.extra_env)
        for name, argv in (("sim", self.config.sim_argv()), ("autopilot", self.config.autopilot_argv())):
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                f = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115
                self._files.append(f)
                proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, text=True, env=env, cwd=self.cwd)
            else:
                proc = subprocess.Popen(
                    argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=self.cwd
                )
                assert proc.stdout is not None
                th = threading.Thread(
                    target=_pump, args=(proc.stdout, f"[{name}] ", self.output or sys.stdout), daemon=True
                )
                th.start()
                self._threads.append(th)
            self.procs[name] = proc

    def poll(self) -> ProcessExit | None:
        """The first process found stopped, or None while both run."""
        for name, proc in self.procs.items():
            rc = proc.poll()
            if rc is not None:
                return ProcessExit(name, rc)
        return None

    def wait(self, timeout_s: float | None = None) -> ProcessExit | None:
        """Block until either process stops (returned) or ``timeout_s`` passes (None)."""
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while end is None or time.monotonic() < end:
            ended = self.poll()
            if ended is not None:
                return ended
            time.sleep(0.1)
        return None

    def stop(self, grace_s: float = 5.0, sig: int = signal.SIGTERM) -> dict[str, int]:
        """Signal both (``sig``), wait up to ``grace_s``, then kill; returns the exit codes."""
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(sig)
        end = time.monotonic() + grace_s
        codes: dict[str, int] = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(timeout=max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[name] = proc.wait()
        for th in self._threads:
            th.join(timeout=2.0)
        for f in self._files:
            f.close()
        self._files.clear()
        return codes

    def __enter__(self) -> SitlProcesses:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def run_sitl(config: SitlConfig, out: TextIO = sys.stdout) -> int:
    """Run the pair until Ctrl-C/SIGTERM or until one dies; say which and why. Returns 0 on a
    requested stop, 1 when a process died on its own."""
    requested: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        requested.append(signum)

    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    sitl = SitlProcesses(config, output=out)
    try:
        sitl.start()
        print(
            f"ftc sitl: vehicle {config.vehicle}, speed {config.speed:g}, "
            f"lockstep {'on' if config.lockstep else 'off'}, GCS udp {config.gcs_port}, "
            f"API udp {config.api_port}, sim udp {config.sim_port} (Ctrl-C to stop)",
            file=out,
            flush=True,
        )
        ended: ProcessExit | None = None
        while not requested and ended is None:
            ended = sitl.wait(0.2)
        if ended is not None:
            print(f"ftc sitl: {ended.text}; stopping the other", file=out, flush=True)
        else:
            print(f"ftc sitl: {signal.Signals(requested[0]).name} received, stopping both", file=out, flush=True)
        codes = sitl.stop(sig=signal.SIGINT if requested and requested[0] == signal.SIGINT else signal.SIGTERM)
        for name, rc in codes.items():
            print(f"ftc sitl: {name} {describe_exit(rc)}", file=out, flush=True)
        return 1 if ended is not None else 0
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
