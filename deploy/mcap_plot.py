#!/usr/bin/env python3
"""Plot an observer's residual statistic against its threshold from a TMS MCAP file.

    pip install mcap matplotlib
    launcher diagnose leak.csv --mcap leak.mcap
    python3 deploy/mcap_plot.py leak.mcap --observer 4 --out leak-observer4.png
    python3 deploy/mcap_plot.py leak.mcap --summary       # text only, no matplotlib needed

The file's channels are those `launcher diagnose --mcap` and `export --mcap` write:
/tms/samples, /tms/observer/1..4 (t_s, k, statistic, threshold, ratio, armed, above,
estimate) and /tms/alarms (the records of `diagnose --json`), JSON messages with JSON
schemas. Without matplotlib, or with --summary, it prints one line per channel instead.
"""

import argparse
import json
import sys

from mcap.exceptions import McapError
from mcap.reader import make_reader

OBSERVERS = [f"/tms/observer/{j}" for j in range(1, 5)]


def read(path):
    """Messages of every channel, decoded: {topic: [dict, ...]} in log-time order."""
    by_topic = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            by_topic.setdefault(channel.topic, []).append(json.loads(message.data))
    return by_topic


def summary(by_topic):
    """One line per channel: message count, time range; per observer its threshold, the
    peak of statistic/threshold and when it first went above."""
    lines = []
    for topic in sorted(by_topic):
        msgs = by_topic[topic]
        t = [m.get("t_s", m.get("t")) for m in msgs]
        line = f"{topic}: {len(msgs)} messages, t {min(t):.3f}..{max(t):.3f} s"
        if topic in OBSERVERS:
            armed = [m for m in msgs if m["ratio"] is not None]
            if armed:
                peak = max(armed, key=lambda m: m["ratio"])
                above = next((m["t_s"] for m in armed if m["above"]), None)
                line += (
                    f", threshold {armed[-1]['threshold']:.4e}"
                    f", peak ratio {peak['ratio']:.3f} at t = {peak['t_s']:.3f} s"
                    + (f", above from t = {above:.3f} s" if above is not None else ", never above")
                )
            else:
                line += ", never armed"
        if topic == "/tms/alarms":
            line += "".join(f"\n  t = {m['t']:.3f} s {m['event']} {m['diagnosis']}" for m in msgs)
        lines.append(line)
    return "\n".join(lines)


def plot(by_topic, observer, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    msgs = by_topic.get(f"/tms/observer/{observer}", [])
    t = [m["t_s"] for m in msgs]
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, [m["statistic"] for m in msgs], label=f"statistic m_{observer}")
    ax.plot(t, [m["threshold"] for m in msgs], "--", label=f"threshold TH_{observer}")
    for a in by_topic.get("/tms/alarms", []):
        ax.axvline(a["t"], color="red", alpha=0.4)
        ax.annotate(f"{a['event']} {a['diagnosis']}", (a["t"], ax.get_ylim()[1]),
                    rotation=90, va="top", fontsize=7)
    ax.set_xlabel("feed time t [s]")
    ax.set_ylabel("statistic")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("file", help="MCAP file from launcher diagnose --mcap or export --mcap")
    p.add_argument("--observer", type=int, default=4, choices=[1, 2, 3, 4])
    p.add_argument("--out", default=None, help="PNG to write [default: FILE with .png]")
    p.add_argument("--summary", action="store_true", help="print a text summary only")
    a = p.parse_args()
    try:
        by_topic = read(a.file)
    except (OSError, ValueError, McapError) as e:
        sys.exit(f"{a.file}: {e}")
    if a.summary:
        print(summary(by_topic))
        return
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("matplotlib is not installed (pip install matplotlib): a text summary instead")
        print(summary(by_topic))
        return
    plot(by_topic, a.observer, a.out or a.file.rsplit(".", 1)[0] + f"-observer{a.observer}.png")


if __name__ == "__main__":
    main()
