#!/usr/bin/env python3
"""The engine against the PyTorch reference: same config, same weights, same threads.

    .venv-ref/bin/python tools/compare_bench.py CONFIG THREADS [--runs 1] [--torch-runs 3]
        [--cpu] [--portable] [--f16] [--bin target/release/sphere] [--out DIR] [--markdown]
        [--omp-wait passive]

1. `sphere bench model --config CONFIG --write-weights DIR/CONFIG.safetensors --runs R
   --json` with LP_NUM_THREADS=THREADS (llvmpipe's thread count): random weights, and
   that run's JSON is the engine side (per-stage device time from timestamp queries).
2. with --cpu also `sphere bench model --backend cpu --weights <same>` (the Rust CPU
   backend; SPHERE_CPU_THREADS=THREADS), as an extra column; with --portable also the
   engine with SPHERE_NO_SUBGROUPS=1 (the kernels that need no subgroup operations,
   i.e. what a device without them runs), as another; with --f16 the engine with
   `--precision f16` (f16 storage of the feature maps), as another.
3. `tools/bench_torch.py --config CONFIG --weights <same> --threads THREADS --json`
   (torch CPU, same machine).
Then a table: stage | engine ms | torch ms | speed ratio (torch ms / engine ms: > 1
means the engine is faster), the totals (sum of the engine's per-stage device times, and
the median wall time of one `engine.run` including host work, upload and read-back),
and memory: the engine's planned activation + weight bytes on the device vs torch's
peak resident set. The raw JSONs are kept in DIR (default out/bench/).

The binary: --bin, else $SPHERE_BIN, else target/release/sphere if it knows
--write-weights, else target/debug/sphere (device times on llvmpipe do not depend on the
Rust profile; host-side wall time does). Only the standard library is used; the torch
side runs with .venv-ref/bin/python (or $SPHERE_TORCH_PYTHON).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def pick_binary(explicit):
    if explicit:
        return explicit
    if os.environ.get("SPHERE_BIN"):
        return os.environ["SPHERE_BIN"]
    rel = os.path.join(ROOT, "target", "release", "sphere")
    if os.path.exists(rel):
        h = subprocess.run([rel, "bench", "model", "--help"], capture_output=True, text=True,
                           env=engine_env(1))
        if "--write-weights" in h.stdout:
            return rel
        print(f"note: {rel} predates --write-weights; using the debug build", file=sys.stderr)
    dbg = os.path.join(ROOT, "target", "debug", "sphere")
    if os.path.exists(dbg):
        return dbg
    sys.exit("no sphere binary: cargo build --release (or pass --bin)")


def engine_env(threads):
    env = dict(os.environ)
    env["LP_NUM_THREADS"] = str(threads)
    env["SPHERE_CPU_THREADS"] = str(threads)  # the cpu backend (and its GEMM)
    env.setdefault("XDG_RUNTIME_DIR", "/tmp/xdg")
    os.makedirs(env["XDG_RUNTIME_DIR"], exist_ok=True)
    return env


def run_json(cmd, env, path):
    print("+ " + " ".join(cmd), file=sys.stderr, flush=True)
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        sys.stderr.write(p.stdout + p.stderr)
        sys.exit(f"failed ({p.returncode}): {' '.join(cmd)}")
    i = p.stdout.index("{")
    data = json.loads(p.stdout[i:])
    with open(path, "w") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
    return data


def stage_map(j):
    return {s["stage"]: s["seconds"] for s in j["stages"]}


def mib(b):
    return "-" if b is None else f"{b / 2**20:.1f} MiB"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("config")
    ap.add_argument("threads", type=int)
    ap.add_argument("--runs", type=int, default=1, help="engine timed runs (after warm-up)")
    ap.add_argument("--torch-runs", type=int, default=3, help="torch timed runs")
    ap.add_argument("--cpu", action="store_true", help="also the engine's --backend cpu")
    ap.add_argument("--backend", default="auto", help="engine backend for the main column")
    ap.add_argument("--portable", action="store_true",
                    help="also the engine without subgroup kernels (SPHERE_NO_SUBGROUPS=1)")
    ap.add_argument("--f16", action="store_true",
                    help="also the engine with --precision f16 (f16 storage)")
    ap.add_argument("--bin", default=None)
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "bench"))
    ap.add_argument("--markdown", action="store_true", help="print a markdown table")
    ap.add_argument("--omp-wait", default="passive", choices=["passive", "active", "inherit"],
                    help="bench_torch.py --omp-wait")
    a = ap.parse_args()

    os.makedirs(a.out, exist_ok=True)
    tag = f"{a.config}-t{a.threads}"
    w = os.path.join(a.out, f"{a.config}.safetensors")
    sphere = pick_binary(a.bin)
    env = engine_env(a.threads)
    def engine(name, backend, weights_flag, extra_env=None, extra_args=()):
        cmd = [sphere, "bench", "model", "--config", a.config, "--backend", backend,
               weights_flag, w, "--runs", str(a.runs), "--json", *extra_args]
        return run_json(cmd, {**env, **(extra_env or {})},
                        os.path.join(a.out, f"engine{name}-{tag}.json"))

    # The first run writes the random weights every later run (and torch) loads.
    eng = engine("", a.backend, "--write-weights")
    cpu = engine("-cpu", "cpu", "--weights") if a.cpu else None
    port = (engine("-portable", a.backend, "--weights", {"SPHERE_NO_SUBGROUPS": "1"})
            if a.portable else None)
    half = (engine("-f16", a.backend, "--weights", extra_args=("--precision", "f16"))
            if a.f16 else None)
    py = os.environ.get("SPHERE_TORCH_PYTHON", os.path.join(ROOT, ".venv-ref", "bin", "python"))
    tor = run_json([py, os.path.join(ROOT, "tools", "bench_torch.py"), "--config", a.config,
                    "--weights", w, "--threads", str(a.threads), "--runs", str(a.torch_runs),
                    "--omp-wait", a.omp_wait, "--json"], dict(os.environ),
                   os.path.join(a.out, f"torch-{tag}.json"))

    es, ts = stage_map(eng), stage_map(tor)
    # Extra engine columns: (header, JSON).
    extras = [(h, j) for h, j in (("engine cpu", cpu), ("portable", port), ("f16", half)) if j]
    stages = [s["stage"] for s in eng["stages"]]
    missing = set(ts) ^ set(stages)
    if missing:
        print(f"warning: stage names differ: {sorted(missing)}", file=sys.stderr)

    head = ["stage", "engine ms", "torch ms", "torch/engine"]
    for h, _ in extras:
        head += [f"{h} ms", f"torch/{h.split()[-1]}"]
    rows = []

    def ratio(t, e):
        return f"{t / e:.2f}x" if e and e > 0 else "-"

    def row(name, t, times):
        r = [name, f"{times[0] * 1e3:.1f}", f"{t * 1e3:.1f}", ratio(t, times[0])]
        for e in times[1:]:
            r += [f"{e * 1e3:.1f}", ratio(t, e)]
        return r

    runs = [eng] + [j for _, j in extras]
    maps = [stage_map(j) for j in runs]
    for s in stages:
        rows.append(row(s, ts.get(s, 0.0), [m.get(s, 0.0) for m in maps]))
    rows.append(row("**sum of stages**" if a.markdown else "sum of stages",
                    sum(ts.values()), [sum(m.values()) for m in maps]))
    rows.append(row("**median wall per frame**" if a.markdown else "median wall per frame",
                    tor["median_seconds"], [j["median_seconds"] for j in runs]))

    print(f"config {a.config}, {a.threads} thread(s); engine: {eng['backend']} "
          f"({os.path.relpath(sphere, ROOT)}, runs {eng['runs']}); torch: {tor['backend']} "
          f"(median of {tor['runs']}); 1-min load average {tor['loadavg_1min']:.2f}; "
          "ratio = torch ms / engine ms, > 1: the engine is faster")
    if a.markdown:
        print("| " + " | ".join(head) + " |")
        print("|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|")
        for r in rows:
            print("| " + " | ".join(r) + " |")
    else:
        widths = [max(len(x[i]) for x in rows + [head]) for i in range(len(head))]
        fmt = lambda r: "  ".join(c.ljust(widths[0]) if i == 0 else c.rjust(widths[i])  # noqa
                                  for i, c in enumerate(r))
        print(fmt(head))
        for r in rows:
            print(fmt(r))
    for name, j in [("engine", eng)] + [(h, j) for h, j in extras if h == "f16"]:
        pa, wb = j.get("planned_activation_bytes"), j.get("weight_bytes")
        dev = None if pa is None or wb is None else pa + wb
        print(f"memory: {name} planned device {mib(dev)} (activations {mib(pa)} planned, "
              f"{mib(j.get('naive_activation_bytes'))} naive; weights {mib(wb)}), process "
              f"peak RSS {mib(j.get('peak_rss_bytes'))}")
    print(f"memory: torch peak RSS {mib(tor['peak_rss_bytes'])} "
          f"({mib(tor['peak_rss_bytes'] - tor['rss_before_forward_bytes'])} above the "
          f"{mib(tor['rss_before_forward_bytes'])} before the first forward)")


if __name__ == "__main__":
    main()
