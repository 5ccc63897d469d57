"""Lines up the latency bench's one-path misses with the RustDDS event-loop trace.

benches/latency/trace_match.py LOGS_DIR

LOGS_DIR is the folder run.sh prints ("logs: ..."), written with TRACE=US set: every node ran
with BAGGER_DDS_LOOP_TRACE=US (vendor/rustdds/src/rtps/loop_trace.rs), so each log holds
`dds-loop-trace long:` lines (a section of its event loop longer than US microseconds, with the
thread's CPU time and context switches), `wake:` lines (the loop woke later than its timer) and
`sec:` lines (each second's longest section). The probe's log has its base on the wall clock
(`probe base: epoch_us=`) and one line per step missed by one path only.

With the arbiter's step trace (arbiter-steps.csv, src/ros/step_trace.rs) it also splits each
missed step's latency into its stages, in ms after the probe sent the observation: each input's
source timestamp (its writer's publish), received (RustDDS's event loop in the arbiter) and
taken (the arbiter's task), and the command handed to DDS; first the medians over all steps of
the measured episode (the probe's send times from probe-steps.csv, BAGGER_PROBE_STEPS), for
comparison.

Prints, for the whole run, each process's long sections grouped by section and detail, and for
each missed step the trace lines of every process that overlap [sent - 2 ms, received].
"""

from __future__ import annotations

import csv
import re
import statistics
import sys
from collections import defaultdict
from pathlib import Path

KV = re.compile(r"(\w+)=(\S+)")
MISS = re.compile(
    r"missed by the (arbiter|relay) only: step (\d+) sent at ([\d.]+) ms .*?; "
    r"arbiter (\S+) ms, relay (\S+) ms"
)


def parse_trace(path: Path) -> list[tuple[str, dict[str, str]]]:
    out = []
    for line in path.read_text(errors="replace").splitlines():
        i = line.find("dds-loop-trace ")
        if i < 0:
            continue
        rest = line[i + len("dds-loop-trace ") :]
        kind, _, fields = rest.partition(":")
        # `detail=` runs to the end of the line (it may hold spaces).
        head, _, detail = fields.partition(" detail=")
        kv = dict(KV.findall(head))
        if detail:
            kv["detail"] = detail
        out.append((kind, kv))
    return out


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    logs = Path(sys.argv[1])
    traces = {p.stem: parse_trace(p) for p in sorted(logs.glob("*.log"))}
    probe_text = (logs / "probe.log").read_text(errors="replace")
    base_m = re.search(r"probe base: epoch_us=(\d+)", probe_text)
    if base_m is None:
        print("trace_match: no 'probe base' line in probe.log")
        return 1
    base = int(base_m.group(1))

    print("event-loop trace, whole run (long sections by process, section, detail):")
    for name, tr in traces.items():
        groups: dict[tuple[str, str], list[int]] = defaultdict(list)
        for kind, kv in tr:
            if kind == "long":
                detail = re.sub(r"len\d+", "len*", kv.get("detail", ""))
                groups[(kv.get("section", "?"), detail)].append(int(kv.get("wall_us", "0")))
        worst = [int(kv.get("worst_us", "0")) for kind, kv in tr if kind == "sec"]
        wakes = [int(kv.get("late_us", "0")) for kind, kv in tr if kind == "wake"]
        if not tr:
            continue
        print(
            f"  {name}: {len(worst)} s traced, longest section per second max "
            f"{max(worst, default=0)} us; late wakes {len(wakes)} (max {max(wakes, default=0)} us)"
        )
        for (section, detail), walls in sorted(groups.items(), key=lambda g: -len(g[1])):
            walls.sort()
            print(
                f"    {section} [{detail}]: {len(walls)} long, median {walls[len(walls) // 2]} us, max {walls[-1]} us"
            )

    # The arbiter's step trace: (kind, step) -> (source, received, taken) in epoch ns.
    steps: dict[tuple[str, int], tuple[int, int, int]] = {}
    csv_path = logs / "arbiter-steps.csv"
    if csv_path.exists():
        with csv_path.open() as f:
            for row in csv.DictReader(f):
                if row["episode"] == "1":  # the probe's measured episode
                    key = (row["kind"], int(row["step"]))
                    if key not in steps:
                        steps[key] = (int(row["source_ns"]), int(row["received_ns"]), int(row["taken_ns"]))
    sent_at: dict[int, float] = {}
    probe_rx: dict[int, int] = {}
    probe_csv = logs / "probe-steps.csv"
    if probe_csv.exists():
        with probe_csv.open() as f:
            rows = list(csv.DictReader(f))
        sent_at = {int(r["step"]): float(r["sent_ms"]) for r in rows}
        probe_rx = {int(r["step"]): int(r["arbiter_dds_rx_ns"] or 0) for r in rows}
        relay_rx = {int(r["step"]): int(r["relay_dds_rx_ns"] or 0) for r in rows}
        period_m = re.search(r"too late > ([\d.]+) ms", probe_text)
        period_ms = float(period_m.group(1)) if period_m else float("inf")

        # The same steps timed to the probe's RustDDS event loop (its receipt, before the
        # probe's task takes the sample): what the probe's own task adds drops out.
        def dds_lat(rx: dict[int, int], k: int) -> float | None:
            t = rx.get(k, 0)
            return (t - base * 1000 - int(sent_at[k] * 1e6)) / 1e6 if t > 0 else None

        only_a = only_r = 0
        for k in sent_at:
            a, r = dds_lat(probe_rx, k), dds_lat(relay_rx, k)
            a_miss = a is None or a > period_ms
            r_miss = r is None or r > period_ms
            only_a += a_miss and not r_miss
            only_r += r_miss and not a_miss
        print(
            "at the probe's DDS receipt (its event loop, before its task): deadlines missed by the "
            f"arbiter and not by the relay: {only_a}; by the relay and not by the arbiter: {only_r}"
        )

    def stages(step: int, sent_ms: float) -> list[tuple[str, float]]:
        sent_ns = base * 1000 + int(sent_ms * 1e6)
        out: list[tuple[str, float]] = []
        for kind in ("observation", "expert", "novice"):
            v = steps.get((kind, step))
            if v is None:
                continue
            for label, t in zip(("sent", "received", "taken"), v, strict=True):
                if t > 0:
                    out.append((f"{kind} {label}", (t - sent_ns) / 1e6))
        c = steps.get(("command", step))
        if c is not None:
            out.append(("command handed", (c[2] - sent_ns) / 1e6))
        if probe_rx.get(step, 0) > 0:
            out.append(("command received by the probe's event loop", (probe_rx[step] - sent_ns) / 1e6))
        return out

    if steps and sent_at:
        cols: dict[str, list[float]] = defaultdict(list)
        for k, t in sent_at.items():
            for label, v in stages(k, t):
                cols[label].append(v)
        print("arbiter step trace, median over the measured episode (ms after the observation was sent):")
        print("  " + ", ".join(f"{label} {statistics.median(v):.3f}" for label, v in cols.items()))
    elif csv_path.exists():
        print("trace_match: arbiter-steps.csv read, but no probe-steps.csv")

    gaps: dict[str, int] = defaultdict(int)
    print("one-path misses against the trace (t: us after the step was sent):")
    for m in MISS.finditer(probe_text):
        who, step, sent_ms = m.group(1), int(m.group(2)), float(m.group(3))
        lat = m.group(4) if who == "arbiter" else m.group(5)
        sent = base + int(sent_ms * 1000)
        end = sent + int(float(lat) * 1000) if lat != "lost" else sent + 20_000
        print(f"  {who} only, step {step}: {who} {lat} ms, other {m.group(5 if who == 'arbiter' else 4)} ms")
        st = stages(step, sent_ms)
        if st:
            print("    arbiter: " + ", ".join(f"{label} {v:+.3f}" for label, v in st))
            # Where the time went: the longest gap along the path (the probe's task last).
            path = [("sent", 0.0)] + sorted(st, key=lambda x: x[1])
            if lat != "lost" and who == "arbiter":
                path.append(("the probe's task", float(lat)))
            gap = max(zip(path, path[1:], strict=False), key=lambda g: g[1][1] - g[0][1])
            where = f"{gap[0][0]} -> {gap[1][0]}"
            if who == "arbiter":
                gaps[where] += 1
            print(f"    longest gap: {gap[1][1] - gap[0][1]:.3f} ms, {where}")
        hits = 0
        for name, tr in traces.items():
            for kind, kv in tr:
                if kind not in ("long", "wake"):
                    continue
                t0 = int(kv.get("epoch_us", "0"))
                t1 = t0 + int(kv.get("wall_us", kv.get("late_us", "0")))
                if t1 >= sent - 2000 and t0 <= end:
                    hits += 1
                    what = (
                        f"{kv.get('section')} wall {kv.get('wall_us')} us cpu {kv.get('cpu_us')} us "
                        f"vcsw {kv.get('vcsw')} ivcsw {kv.get('ivcsw')} [{kv.get('detail', '')}]"
                        if kind == "long"
                        else f"woke {kv.get('late_us')} us late"
                    )
                    print(f"    {name}: t={t0 - sent:+d} {what}")
        if hits == 0:
            print("    (no long section nor late wake in any process's event loop)")
    if gaps:
        print(
            "arbiter-only misses by their longest gap: "
            + "; ".join(f"{w}: {n}" for w, n in sorted(gaps.items(), key=lambda g: -g[1]))
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
