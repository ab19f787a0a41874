"""Outputs of a bus run: the bus log (python-can readers and writers), its decoded CSV, a plot,
the summary against the in-process SIL."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

METRIC_KEYS = ("peak_body_acc", "rms_body_acc", "rms_body_acc_wk", "peak_stroke_ratio",
               "peak_tyre_load_ratio", "peak_force_ratio", "peak_current_a", "avg_power_regen_w",
               "avg_power_terminal_w", "voltage_saturation_fraction")


LOG_FORMATS = {".log": "candump", ".asc": "Vector ASC", ".blf": "Vector BLF"}


def read_log(path: Path) -> list[tuple[float, str, int, bytes]]:
    """Frames of a bus log (candump ``.log``, ``.asc``, ``.blf``; python-can's ``LogReader``):
    (timestamp s, channel, arbitration ID, data). CAN FD frames included."""
    import can
    out = []
    with can.LogReader(str(path)) as reader:
        for m in reader:
            if m.is_error_frame:
                continue
            out.append((float(m.timestamp), str(m.channel) if m.channel is not None else "",
                        int(m.arbitration_id), bytes(m.data)))
    return out


def convert_log(src: Path, dest: Path) -> None:
    """Write the frames of the log ``src`` to ``dest`` in the format of its extension (python-can's
    ``LogReader`` and ``Logger``: candump ``.log``, Vector ``.asc``, ``.blf``)."""
    import can
    if Path(dest).suffix.lower() not in LOG_FORMATS:
        raise ValueError(f"unknown log format {dest}")
    with can.LogReader(str(src)) as reader, can.Logger(str(dest)) as writer:
        for m in reader:
            writer.on_message_received(m)


def decoded_csv(log: Path, dbs) -> str:
    """One row per frame, decoded with cantools: timestamp, interface, id, message, signals."""
    frames = read_log(log)
    by_id = {}
    for db in dbs:
        for m in db.messages:
            by_id[m.frame_id] = m
    cols: list[str] = []
    for m in by_id.values():
        for s in m.signals:
            if s.name not in cols:
                cols.append(s.name)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["timestamp_s", "interface", "id", "message", *cols])
    for ts, iface, ident, data in frames:
        m = by_id.get(ident)
        if m is None:
            w.writerow([f"{ts:.6f}", iface, f"0x{ident:03X}", "UNKNOWN"] + [""] * len(cols))
            continue
        try:
            sig = m.decode(data, decode_choices=False)
        except Exception:  # noqa: BLE001 - a malformed frame is logged as such, not decoded
            w.writerow([f"{ts:.6f}", iface, f"0x{ident:03X}", m.name + " (malformed)"] + [""] * len(cols))
            continue
        w.writerow([f"{ts:.6f}", iface, f"0x{ident:03X}", m.name] +
                   [("%.9g" % sig[c]) if c in sig else "" for c in cols])
    return buf.getvalue()


def plot_png(bus, sil, title: str) -> bytes:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    t = bus.t
    ax[0].plot(t, 1e3 * sil.states[:, 0], "k-", lw=2.5, alpha=0.35, label="in-process SIL")
    ax[0].plot(t, 1e3 * bus.states[:, 0], "C0-", lw=1, label="over vcan")
    ax[0].set_ylabel("stroke (mm)")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, sil.body_acc, "k-", lw=2.5, alpha=0.35)
    ax[1].plot(t, bus.body_acc, "C1-", lw=1)
    ax[1].set_ylabel("body acc. (m/s$^2$)")
    ax[2].plot(t, bus.i_ref, "C2-", lw=1, label="i_ref applied by the drive")
    ax[2].plot(t, bus.current, "C3-", lw=1, label="motor current")
    ax[2].set_ylabel("current (A)")
    ax[2].legend(loc="upper right")
    ax[3].plot(t, 1e3 * (bus.states[:, 0] - sil.states[:, 0]), "C4-", lw=1)
    ax[3].set_ylabel("stroke diff. (mm)")
    ax[3].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def summary(bus_m: dict, sil_m: dict, q_m: dict, extra: dict) -> tuple[str, dict]:
    lines = [f"{'metric':28s} {'over vcan':>14s} {'SIL (quantised)':>16s} {'in-process SIL':>15s} {'bus - SIL':>12s}"]
    table = {}
    for k in METRIC_KEYS:
        b, q, s = bus_m[k], q_m[k], sil_m[k]
        lines.append(f"{k:28s} {b:14.6g} {q:16.6g} {s:15.6g} {b - s:12.3g}")
        table[k] = {"bus": b, "sil_quantised": q, "sil": s}
    lines.append("")
    for k, v in extra.items():
        if isinstance(v, (dict, list)):
            continue
        lines.append(f"{k:28s} {v}")
    return "\n".join(lines) + "\n", {"metrics": table, **extra}


def rt_stats(rt: dict) -> dict:
    if not rt or "latency_s" not in rt:
        return {}
    lat = np.asarray(rt["latency_s"], float)
    got = lat[np.isfinite(lat)]
    pct = {f"latency_p{p}_us": float(np.percentile(got, p) * 1e6) if got.size else None
           for p in (50, 90, 99)}
    return {"cycles": int(lat.size), "missed_deadlines": int(np.count_nonzero(rt["missed"])),
            "missed_fraction": float(np.mean(rt["missed"])), **pct,
            "schedule_slips": int(rt.get("slips", 0))}


def to_json(d: dict) -> str:
    return json.dumps(d, indent=1, sort_keys=True, default=float) + "\n"
