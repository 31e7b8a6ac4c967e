"""Markdown tables of the JSON lines in bench/results/ (docs/benchmarks.md, docs/sharding.md).

    python bench/report.py [--results bench/results] [--since 2026-12-14T02:00]

Prints, per results file, one table of every measurement (the last line of each key wins) with
the load average it ran at, and the issue-8 ratios that the rows allow. Reads only; measures
nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parent


def rows_of(path: Path, since: str = "") -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            if r.get("timestamp", "") >= since:
                out.append(r)
    return out


def fmt(v, digits: int = 3) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v != v:
            return ""
        if abs(v) >= 1e4 or (0 < abs(v) < 1e-2):
            m, e = f"{v:.{digits - 1}e}".split("e")
            return f"{m}e{int(e)}"
        return f"{v:.{digits}g}"
    if isinstance(v, list):
        return " ".join(fmt(x) for x in v)
    return str(v)


def table(rows: list[dict], cols: list[tuple[str, str]]) -> str:
    head = "| " + " | ".join(h for h, _ in cols) + " |"
    sep = "|" + "|".join("---" for _ in cols) + "|"
    body = ["| " + " | ".join(fmt(r.get(k)) for _, k in cols) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def fleet_tables(rows: list[dict]) -> str:
    """Every fleet measurement (repeats kept: on a shared host they differ), the peers each
    against the work-unit row of its own invocation (the last one before it at the same N), and
    each variant against the work-unit row nearest in time at the same N."""
    fl = sorted(
        (r for r in rows if r.get("bench") == "fleet" and "error" not in r),
        key=lambda r: (r["variant"], r["n"], r["timestamp"]),
    )
    peers = [r for r in rows if r.get("bench") == "peer"]
    for r in fl + peers:
        r["la1"] = (r.get("loadavg") or [None])[0]
        r["mb"] = r["bytes_per_boat"] / 1e3 if r.get("bytes_per_boat") else None
        r["time"] = r["timestamp"][11:16]
    out = [
        table(
            fl,
            [
                ("variant", "variant"),
                ("N", "n"),
                ("K", "steps"),
                ("boat-steps/s", "boat_steps_per_s"),
                ("boat-steps per CPU-s", "boat_steps_per_cpu_s"),
                ("cores busy", "cores_busy"),
                ("compile (s)", "compile_s"),
                ("compile CPU (s)", "compile_cpu_s"),
                ("kB/boat", "mb"),
                ("device", "device_kind"),
                ("load (1 min)", "la1"),
                ("UTC", "time"),
            ],
        )
    ]
    wu = [r for r in fl if r["variant"] == "work_unit"]
    pr = []
    for r in sorted(peers, key=lambda r: (r["n"], r["timestamp"], r["peer"])):
        before = [w for w in wu if w["n"] == r["n"] and w["timestamp"] <= r["timestamp"]]
        wj = before[-1] if before else None
        pr.append(
            {
                "peer": r["peer"],
                "n": r["n"],
                "bs": r["boat_steps_per_s"],
                "bcs": r.get("boat_steps_per_cpu_s"),
                "wj": wj["boat_steps_per_s"] if wj else None,
                "ratio": wj["boat_steps_per_s"] / r["boat_steps_per_s"] if wj else None,
                "cratio": (
                    wj["boat_steps_per_cpu_s"] / r["boat_steps_per_cpu_s"]
                    if wj and r.get("boat_steps_per_cpu_s")
                    else None
                ),
                "la1": r["la1"],
                "time": r["time"],
            }
        )
    if pr:
        out.append(
            table(
                pr,
                [
                    ("peer", "peer"),
                    ("N", "n"),
                    ("peer boat-steps/s", "bs"),
                    ("peer per CPU-s", "bcs"),
                    ("wavejax boat-steps/s", "wj"),
                    ("wavejax / peer (wall)", "ratio"),
                    ("wavejax / peer (CPU-s)", "cratio"),
                    ("load", "la1"),
                    ("UTC", "time"),
                ],
            )
        )
    rat = []
    for r in fl:
        same = [w for w in wu if w["n"] == r["n"]]
        if r["variant"] == "work_unit" or not same:
            continue
        b = min(same, key=lambda w: abs(_secs(w["timestamp"]) - _secs(r["timestamp"])))
        rat.append(
            {
                "v": r["variant"],
                "n": r["n"],
                "w": r["boat_steps_per_s"] / b["boat_steps_per_s"],
                "c": r["boat_steps_per_cpu_s"] / b["boat_steps_per_cpu_s"],
                "t": f"{r['time']} / {b['time']}",
            }
        )
    if rat:
        out.append(
            table(
                rat,
                [
                    ("variant / work_unit", "v"),
                    ("N", "n"),
                    ("wall", "w"),
                    ("per CPU-s", "c"),
                    ("UTC (variant / work unit)", "t"),
                ],
            )
        )
    return "\n\n".join(out)


def _secs(ts: str) -> float:
    import datetime

    return datetime.datetime.fromisoformat(ts).timestamp()


def generic(rows: list[dict], keys: list[str]) -> str:
    for r in rows:
        r["la1"] = (r.get("loadavg") or [None])[0]
    return table(rows, [(k, k) for k in keys] + [("load", "la1")])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", default=str(HERE / "results"))
    ap.add_argument("--since", default="", help="only lines with a timestamp ≥ this")
    args = ap.parse_args(argv)
    for f in sorted(Path(args.results).glob("*.jsonl")):
        rows = rows_of(f, args.since)
        if not rows:
            continue
        print(f"\n### {f.name}\n")
        if f.name.startswith("run_"):
            print(fleet_tables(rows))
        elif f.name.startswith("shard_"):
            print(
                generic(
                    rows,
                    [
                        "variant",
                        "n",
                        "devices",
                        "mode",
                        "padded_n",
                        "steps",
                        "boat_steps_per_s",
                        "cpu_us_per_boat_step",
                        "compile_s",
                        "speedup",
                        "efficiency",
                        "device_kind",
                    ],
                )
            )
        elif f.name.startswith("profile_"):
            st = [r for r in rows if r.get("bench") == "stage"]
            pg = [r for r in rows if r.get("bench") == "programs"]
            if pg:
                print(
                    generic(
                        pg,
                        [
                            k
                            for k in pg[-1]
                            if k
                            in (
                                "n",
                                "hlo_modules",
                                "while_loops",
                                "fusions",
                                "host_callbacks",
                                "custom_calls",
                                "rollout_compiles_first_call",
                                "rollout_compiles_second_call",
                                "device_kind",
                            )
                        ],
                    )
                )
                print()
            print(
                generic(
                    st,
                    [
                        "stage",
                        "ms",
                        "cpu_ms",
                        "pct_of_step_cpu",
                        "boat_steps_per_s",
                        "compile_s",
                        "n",
                        "device_kind",
                    ],
                )
            )
        elif f.name.startswith("accuracy_"):
            acc = [r for r in rows if r.get("bench") == "accuracy"]
            stp = [r for r in rows if r.get("bench") == "accuracy_step"]
            print(
                generic(
                    acc,
                    [
                        "mode",
                        "height_err_max_m",
                        "normal_err_max_deg",
                        "vvel_err_max_mps",
                        "samples_per_s",
                        "samples_per_cpu_s",
                        "meets_targets",
                    ],
                )
            )
            print()
            print(
                generic(
                    stp,
                    ["role", "mode", "n", "boat_steps_per_s", "boat_steps_per_cpu_s", "compile_s"],
                )
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
