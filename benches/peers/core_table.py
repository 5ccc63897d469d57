#!/usr/bin/env python3
"""Prints the side-by-side table of benches/run_core_peers.sh from the files it wrote in DIR:
bagger.jsonl (benches/core_peers.rs), criterion.txt (benches/core.rs), numpy.jsonl,
sklearn.jsonl. Ratios are peer time / bagger time. sklearn's exact GP at sizes it was not run
at is extrapolated as O(n^3) from its largest measured size, and marked so."""
import json
import os
import re
import sys

UNIT = {"ps": 1e-12, "ns": 1e-9, "µs": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0}


def jsonl(path):
    if not os.path.exists(path):
        return []
    return [json.loads(line) for line in open(path) if line.strip().startswith("{")]


def criterion(path):
    """Median point estimate of every criterion benchmark in the log."""
    out, name = {}, None
    if not os.path.exists(path):
        return out
    for line in open(path):
        m = re.match(r"^(\S+/\S+)\s*(time:.*)?$", line.rstrip())
        if m and not line.startswith("Benchmarking"):
            name = m.group(1)
        t = re.search(r"time:\s+\[(\S+) (\S+) (\S+) (\S+) (\S+) (\S+)\]", line)
        if t and name:
            out[name] = float(t.group(3)) * UNIT[t.group(4)]
    return out


def fmt(s):
    if s is None:
        return "n/a"
    if s < 1e-3:
        return f"{s * 1e6:.2f} us"
    if s < 1:
        return f"{s * 1e3:.1f} ms"
    return f"{s:.2f} s"


def main():
    d = sys.argv[1]
    rust = {r["bench"]: r for r in jsonl(os.path.join(d, "bagger.jsonl"))}
    crit = criterion(os.path.join(d, "criterion.txt"))
    npy = {r["bench"]: r for r in jsonl(os.path.join(d, "numpy.jsonl")) if r.get("impl") == "numpy"}
    torch = [r for r in jsonl(os.path.join(d, "numpy.jsonl")) if r.get("impl") == "pytorch"]
    sk = {int(r["bench"].split("/")[1]): r for r in jsonl(os.path.join(d, "sklearn.jsonl"))}
    rows = []
    dec = rust.get("decision", {}).get("seconds")
    rows.append(("BAgger decision p50 (11-d, psi 2x16, M=32)", dec, "NumPy", npy.get("decision", {}).get("seconds"), ""))
    rows.append(("novice action p50 (2x16)", rust.get("novice_act", {}).get("seconds"), "", None, ""))
    if "decision/bagger_reacher" in crit:
        rows.append(("  (criterion mean of the decision)", crit["decision/bagger_reacher"], "", None, ""))
    for n in (1000, 5000, 25000):
        rows.append((f"retrain novice+psi, 20 epochs, |D|={n}", crit.get(f"retrain/{n}"), "NumPy", npy.get(f"retrain/{n}", {}).get("seconds"), ""))
    print("| benchmark | bagger (Rust) | peer | peer time | ratio (peer / bagger) |")
    print("|---|---|---|---|---|")
    for name, b, pn, p, _note in rows:
        ratio = f"{p / b:.1f}x" if (b and p) else ""
        print(f"| {name} | {fmt(b)} | {pn} | {fmt(p) if pn else ''} | {ratio} |")
    if torch:
        for r in torch:
            print(f"| PyTorch {r['bench']} | | PyTorch | {fmt(r.get('seconds'))} | {r.get('note', '')} |")
    print()
    print("| GP fit (+ predict 1000 held-out) | n | fit | predict | held-out UCB coverage | RMSE | sklearn exact fit | fit ratio (sklearn / bagger) | sklearn coverage |")
    print("|---|---|---|---|---|---|---|---|---|")
    nmax = max(sk) if sk else None
    for key in sorted(rust, key=lambda k: (k.split("/")[0], int(k.split("/")[1]) if "/" in k else 0)):
        r = rust[key]
        if not key.startswith("gp_"):
            continue
        kind, n = key[3:].split("/")
        n = int(n)
        if n in sk:
            skf, skc, mark = sk[n]["fit_s"], f"{sk[n]['coverage']:.3f}", ""
        elif nmax is not None and n > nmax:
            skf = sk[nmax]["fit_s"] * (n / nmax) ** 3
            skc, mark = f"(at n={nmax}: {sk[nmax]['coverage']:.3f})", f" (O(n^3) extrapolation from n={nmax}, not measured)"
        else:
            skf, skc, mark = None, "", ""
        ratio = f"{skf / r['fit_s']:.1f}x{mark}" if skf else ""
        print(f"| bagger {kind} | {n} | {fmt(r['fit_s'])} | {fmt(r['predict_s'])} | {r['coverage']:.3f} | {r['rmse']:.4f} | {fmt(skf)}{' (extrapolated)' if mark else ''} | {ratio} | {skc} |")
    for n in sorted(sk):
        r = sk[n]
        print(f"| sklearn exact | {n} | {fmt(r['fit_s'])} | {fmt(r['predict_s'])} | {r['coverage']:.3f} | {r['rmse']:.4f} | | | |")


if __name__ == "__main__":
    main()
