"""``ftc plot IN.tlog|IN.ulg -o OUT.png``: report-style figures from a tlog or a ULog (matplotlib, Agg backend).

Only standard messages are used, so tlogs recorded from a real PX4 SITL work too: ATTITUDE (Euler
angles, body rates), ACTUATOR_OUTPUT_STATUS or SERVO_OUTPUT_RAW (rotor commands), ESC_STATUS
(rotor speeds), NAMED_VALUE_FLOAT (rotor effectiveness LAM1..LAM4, LAM1_CTL..LAM4_CTL and any other values such as
thrust / torques), LOCAL_POSITION_NED / GLOBAL_POSITION_INT (position, altitude). Vertical lines
mark HEARTBEAT custom_mode changes and STATUSTEXTs about faults, detection and FTC.

A ULog (``.ulg``, the autopilot's flight log or PX4's) is read with pyulog: PX4's topics
vehicle_attitude (Euler angles), vehicle_angular_velocity (body rates), actuator_motors (rotor
commands), vehicle_local_position (position, altitude) and the autopilot's own ftc_rotor_fdi
(LAMi, LAMi_CTL); vehicle_status marks mode and arming changes, logged messages the events.

Time axis: the vehicle's boot time in seconds (time_boot_ms / time_usec of the messages, i.e.
simulated time in SITL), so runs faster than real time plot on their own time scale.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ftc_common.tlog import TlogTruncation, read_tlog
from gcs_tools.client import Message, mavlink2, mode_name

EVENT_PATTERN = re.compile(r"inject|fail|fault|ftc|isolat|(motor|rotor) \d+.*detect", re.IGNORECASE)
_MAX_BOOT_US = 10**14  # larger time_usec values are Unix times, not boot times


@dataclass(frozen=True)
class PlotEvent:
    t_s: float
    kind: str  # "mode", "armed", "status"
    text: str


@dataclass
class TlogSeries:
    """Time series extracted from a tlog: name -> (times s, values)."""

    series: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)
    events: list[PlotEvent] = field(default_factory=list)
    messages: int = 0
    truncation: TlogTruncation | None = None

    def add(self, name: str, t_s: float, value: float) -> None:
        ts, vs = self.series.setdefault(name, ([], []))
        ts.append(t_s)
        vs.append(value)

    def has(self, prefix: str) -> bool:
        return any(k.startswith(prefix) for k in self.series)


def _text(value: str | bytes) -> str:
    if isinstance(value, bytes | bytearray):
        value = value.decode("ascii", "replace")
    return value.split("\x00", 1)[0]


def extract_series(path: str | Path, target_system: int = 1) -> TlogSeries:
    """Decode the tlog with pymavlink and collect the plotted series and events."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    out = TlogSeries()
    reader = read_tlog(path)
    clock_s: float | None = None
    first_unix_us: int | None = None
    last_mode: tuple[int, bool] | None = None
    for rec in reader:
        if first_unix_us is None:
            first_unix_us = rec.t_unix_us
        try:
            msgs = mav.parse_buffer(rec.raw) or []
        except Exception:
            continue
        for msg in msgs:
            if msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != target_system:
                continue
            out.messages += 1
            t_own = _own_time_s(msg)
            if t_own is not None:
                clock_s = t_own
            t = clock_s if clock_s is not None else (rec.t_unix_us - first_unix_us) * 1e-6
            _collect(out, msg, t)
            mtype = msg.get_type()
            if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != mavlink2.MAV_TYPE_GCS:
                state = (int(msg.custom_mode), bool(msg.base_mode & 128))
                if last_mode is not None and state[0] != last_mode[0]:
                    out.events.append(PlotEvent(t, "mode", mode_name(msg.base_mode, msg.custom_mode)))
                if last_mode is not None and state[1] != last_mode[1]:
                    out.events.append(PlotEvent(t, "armed", "armed" if state[1] else "disarmed"))
                last_mode = state
            elif mtype == "STATUSTEXT":
                text = _text(msg.text)
                if EVENT_PATTERN.search(text):
                    out.events.append(PlotEvent(t, "status", text))
    out.truncation = reader.truncation
    return out


def _quat_euler_deg(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles [deg] of an (N, 4) array of [w, x, y, z] quaternions."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(roll), np.degrees(pitch), np.degrees(yaw)


# PX4 vehicle_status.nav_state -> mode label (the modes a multicopter flies)
_NAV_STATE_LABEL = {
    0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO.MISSION", 4: "AUTO.LOITER", 5: "AUTO.RTL", 10: "ACRO",
    12: "DESCEND", 14: "OFFBOARD", 15: "STABILIZED", 17: "AUTO.TAKEOFF", 18: "AUTO.LAND",
}  # fmt: skip


def extract_ulog_series(path: str | Path) -> TlogSeries:
    """Read a ULog with pyulog and collect the series and events :func:`plot_tlog` draws
    (ValueError naming the problem if it is not a ULog)."""
    from pyulog import ULog
    from pyulog.core import ULogException

    try:
        ulog = ULog(str(path))
    except (ULogException, struct.error, UnicodeDecodeError, IndexError) as e:
        raise ValueError(f"{path}: not a readable ULog file: {e}") from None
    out = TlogSeries()
    data = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}

    def add(name: str, ts: np.ndarray, vs: np.ndarray) -> None:
        ok = np.isfinite(vs)
        if ok.any():
            out.series[name] = ([float(t) for t in ts[ok]], [float(v) for v in vs[ok]])

    for d in data.values():
        out.messages += len(d["timestamp"])
    if "vehicle_attitude" in data:
        d = data["vehicle_attitude"]
        ts = d["timestamp"] * 1e-6
        q = np.column_stack([d[f"q[{i}]"] for i in range(4)]).astype(float)
        for key, vs in zip(("euler.roll", "euler.pitch", "euler.yaw"), _quat_euler_deg(q), strict=True):
            add(key, ts, vs)
    if "vehicle_angular_velocity" in data:
        d = data["vehicle_angular_velocity"]
        for key, i in (("rate.p", 0), ("rate.q", 1), ("rate.r", 2)):
            add(key, d["timestamp"] * 1e-6, d[f"xyz[{i}]"].astype(float))
    if "actuator_motors" in data:
        d = data["actuator_motors"]
        for i in range(12):
            if f"control[{i}]" in d:
                add(f"cmd.{i + 1}", d["timestamp"] * 1e-6, d[f"control[{i}]"].astype(float))
    if "ftc_rotor_fdi" in data:
        d = data["ftc_rotor_fdi"]
        i = 0
        while f"lambda_est[{i}]" in d:
            add(f"lam.LAM{i + 1}", d["timestamp"] * 1e-6, d[f"lambda_est[{i}]"].astype(float))
            add(f"lam.LAM{i + 1}_CTL", d["timestamp"] * 1e-6, d[f"lambda_ctl[{i}]"].astype(float))
            i += 1
    if "vehicle_local_position" in data:
        d = data["vehicle_local_position"]
        ts = d["timestamp"] * 1e-6
        add("pos.N", ts, d["x"].astype(float))
        add("pos.E", ts, d["y"].astype(float))
        add("alt.local", ts, -d["z"].astype(float))
    if "vehicle_status" in data:
        d = data["vehicle_status"]
        last: tuple[int, int] | None = None
        for t, nav, arm in zip(d["timestamp"], d["nav_state"], d["arming_state"], strict=True):
            state = (int(nav), int(arm))
            if last is not None and state[0] != last[0]:
                out.events.append(PlotEvent(t * 1e-6, "mode", _NAV_STATE_LABEL.get(state[0], f"nav_state {state[0]}")))
            if last is not None and state[1] != last[1]:
                out.events.append(PlotEvent(t * 1e-6, "armed", "armed" if state[1] == 2 else "disarmed"))
            last = state
    for m in ulog.logged_messages:
        if EVENT_PATTERN.search(m.message):
            out.events.append(PlotEvent(m.timestamp * 1e-6, "status", m.message))
    return out


def _own_time_s(msg: Message) -> float | None:
    fields = msg.get_fieldnames()
    if "time_boot_ms" in fields:
        return float(msg.time_boot_ms) * 1e-3
    if "time_usec" in fields and 0 < int(msg.time_usec) < _MAX_BOOT_US:
        return float(msg.time_usec) * 1e-6
    return None


def _collect(out: TlogSeries, msg: Message, t: float) -> None:
    mtype = msg.get_type()
    if mtype == "ATTITUDE":
        out.add("euler.roll", t, math.degrees(msg.roll))
        out.add("euler.pitch", t, math.degrees(msg.pitch))
        out.add("euler.yaw", t, math.degrees(msg.yaw))
        out.add("rate.p", t, msg.rollspeed)
        out.add("rate.q", t, msg.pitchspeed)
        out.add("rate.r", t, msg.yawspeed)
    elif mtype == "ACTUATOR_OUTPUT_STATUS":
        n = int(msg.active) if 0 < int(msg.active) <= 8 else 4
        for i, v in enumerate(list(msg.actuator)[: min(n, 8)]):
            out.add(f"cmd.{i + 1}", t, float(v))
    elif mtype == "SERVO_OUTPUT_RAW":
        for i in range(4):
            raw = getattr(msg, f"servo{i + 1}_raw")
            out.add(f"servo.{i + 1}", t, (raw - 1000) / 1000.0)
    elif mtype == "ESC_STATUS":
        base = int(msg.index)
        for i, rpm in enumerate(list(msg.rpm)):
            out.add(f"speed.{base + i + 1}", t, rpm * 2 * math.pi / 60.0)
    elif mtype == "NAMED_VALUE_FLOAT":
        name = _text(msg.name)
        out.add(("lam." if name.startswith("LAM") else "nvf.") + name, t, float(msg.value))
    elif mtype == "LOCAL_POSITION_NED":
        out.add("pos.N", t, msg.x)
        out.add("pos.E", t, msg.y)
        out.add("alt.local", t, -msg.z)
    elif mtype == "GLOBAL_POSITION_INT":
        out.add("alt.rel", t, msg.relative_alt * 1e-3)


def _drop_idle_speeds(series: TlogSeries) -> None:
    for k in [k for k in series.series if k.startswith("speed.")]:
        if not any(series.series[k][1]):
            del series.series[k]


def plot_tlog(path: str | Path, out_png: str | Path, title: str | None = None) -> TlogSeries:
    """Write the figure of the tlog at ``path`` to ``out_png``; returns the extracted data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    is_ulog = Path(path).suffix.lower() == ".ulg"
    data = extract_ulog_series(path) if is_ulog else extract_series(path)
    _drop_idle_speeds(data)
    if "euler.yaw" in data.series:  # unwrap so a spinning vehicle's yaw grows like in the report
        ts, yaw = data.series["euler.yaw"]
        data.series["euler.yaw"] = (ts, [float(v) for v in np.degrees(np.unwrap(np.radians(yaw)))])
    if data.messages == 0:
        raise ValueError(
            f"{path}: no logged data in this ULog"
            if is_ulog
            else f"{path}: no MAVLink messages from the vehicle in this tlog"
        )
    panels: list[tuple[str, str, list[str]]] = []
    s = data.series
    if data.has("euler."):
        panels.append(("Euler angles", "[deg]", ["euler.roll", "euler.pitch", "euler.yaw"]))
        panels.append(("Body rates", "[rad/s]", ["rate.p", "rate.q", "rate.r"]))
    cmd_keys = sorted(k for k in s if k.startswith("cmd.")) or sorted(k for k in s if k.startswith("servo."))
    if cmd_keys:
        panels.append(("Rotor commands", "[0..1]", cmd_keys))
    speed_keys = sorted(k for k in s if k.startswith("speed."))
    if speed_keys:
        panels.append(("Rotor speeds", "[rad/s]", speed_keys))
    lam_keys = sorted(k for k in s if k.startswith("lam."))
    if lam_keys:
        lam_title = "Rotor effectiveness (LAMi: estimate, LAMi_CTL: used by the controller)"
        panels.append((lam_title, "lambda [-]", lam_keys))
    nvf_keys = sorted(k for k in s if k.startswith("nvf."))
    thrust_keys = [k for k in nvf_keys if "THR" in k.upper()]
    other_keys = [k for k in nvf_keys if k not in thrust_keys]
    if thrust_keys:
        panels.append(("Thrust (NAMED_VALUE_FLOAT)", "", thrust_keys))
    if other_keys:
        panels.append(("Torques / other values (NAMED_VALUE_FLOAT)", "", other_keys))
    alt_keys: list[str] = [k for k in ("alt.local", "alt.rel") if k in s]
    if alt_keys:
        panels.append(("Altitude", "[m]", alt_keys))
    if "pos.N" in s:
        panels.append(("Position (local NED)", "[m]", ["pos.N", "pos.E"]))
    if not panels:
        raise ValueError(f"{path}: none of the plotted messages (ATTITUDE, actuator outputs, positions) found")

    # fixed margins in inches instead of tight_layout (which measures every tick label of every
    # panel first: about a third of the figure's time): left for the y labels, top for the title,
    # between the panels for their titles, bottom for the x labels
    n_p = len(panels)
    height_in = 2.3 * n_p + 0.8
    top_in, bottom_in, gap_in = 0.45, 0.55, 0.5
    axes_in = (height_in - top_in - bottom_in - (n_p - 1) * gap_in) / n_p
    fig, axes = plt.subplots(n_p, 1, figsize=(10, height_in), sharex=True, squeeze=False)
    fig.subplots_adjust(
        left=0.1, right=0.985, top=1.0 - top_in / height_in, bottom=bottom_in / height_in, hspace=gap_in / axes_in
    )
    labels = {
        "euler.roll": "roll φ",
        "euler.pitch": "pitch θ",
        "euler.yaw": "yaw ψ",
        "rate.p": "p",
        "rate.q": "q",
        "rate.r": "r",
        "alt.local": "-D (local)",
        "alt.rel": "relative alt",
        "pos.N": "N",
        "pos.E": "E",
    }
    for ax, (name, unit, keys) in zip(axes[:, 0], panels, strict=True):
        for k in keys:
            ts, vs = s[k]
            label = labels.get(k) or k.split(".", 1)[1]
            if k.startswith(("cmd.", "servo.", "speed.")):
                label = f"rotor {label}"
            ax.plot(ts, vs, label=label, linewidth=1.0)
        ax.set_title(name, fontsize=9, loc="left")
        ax.set_ylabel(unit)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=min(4, len(keys)))
        for ev in data.events:
            color = {"mode": "tab:gray", "armed": "tab:green"}.get(ev.kind, "tab:red")
            ax.axvline(ev.t_s, color=color, linestyle="--", linewidth=0.8, alpha=0.8)
    top = axes[0, 0]
    ymax = top.get_ylim()[1]
    for ev in data.events:
        top.text(
            ev.t_s,
            ymax,
            ev.text[:30],
            rotation=90,
            va="top",
            ha="right",
            fontsize=6,
            color={"mode": "dimgray", "armed": "green"}.get(ev.kind, "red"),
        )
    axes[-1, 0].set_xlabel("time since boot [s]")
    fig.suptitle(title or Path(path).name, fontsize=10, y=1.0 - 0.12 / height_in, va="top")
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return data
