"""Turn bench/throughput.py's throughput.json files into docs/performance.md's table and plot.

    python -m bench.report RUN/throughput.json [MORE.json ...] [--png throughput.png]

Prints a Markdown table (one row per variant that ran: card, date, num_envs, env steps/s, compile
s, peak GPU memory), then per num_envs the two target ratios (rcpo-jax / Brax PPO, rcpo-jax /
limit) and the compile-time comparison, each computed only from variants of the same file (one
device run, one card), and writes a PNG of env steps/s against num_envs for the three.

Nothing here measures: every number comes from the JSON files given.
"""

import argparse
import json
import sys
from typing import Any, Dict, List, Optional

KINDS = ("limit", "ppo", "rcpo")
LABELS = {"limit": "limit (raw env, random actions)", "ppo": "Brax PPO", "rcpo": "rcpo-jax train_step"}
TARGET_NUM_ENVS = 4096  # issue 6 sets its targets at this num_envs:
TARGET_VS_PPO = 1.1  # rcpo-jax >= 1.1x Brax PPO's env steps/s
TARGET_VS_LIMIT = 0.8  # and >= 0.8x the raw env limit


def load(path: str) -> Dict[str, Any]:
    """One throughput.json as written by bench/throughput.py (header keys plus ``results``)."""
    with open(path) as f:
        doc = json.load(f)
    if "results" not in doc:
        raise ValueError(f"{path}: no 'results' list; is it bench/throughput.py's throughput.json?")
    doc["_path"] = path
    return doc


def _card(doc: Dict[str, Any]) -> str:
    return (doc.get("gpu") or {}).get("name") or "(no GPU name)"


def _is_plain(r: Dict[str, Any]) -> bool:
    """``KIND-N`` itself, not a suffixed variant (``-triton``, ``-epochs1``)."""
    return r["name"] == f"{r['kind']}-{r['num_envs']}"


def _against(ratio: Optional[float], target: float, num_envs: int) -> str:
    """A ratio as text; at TARGET_NUM_ENVS (where issue 6 sets the targets) with met / missed."""
    text = _num(ratio, "{:.2f}x")
    if ratio is not None and num_envs == TARGET_NUM_ENVS:
        text += f" (target >= {target}x: " + ("met" if ratio >= target else "missed") + ")"
    return text


def main_variants(doc: Dict[str, Any]) -> Dict[str, Dict[int, Dict[str, Any]]]:
    """The plain ``KIND-N`` variants that finished, as ``{kind: {num_envs: result}}``.

    Triton and one-epoch variants (names with a suffix) are left out: they answer other questions
    (a flag's effect, where the time goes) and are listed apart by ``markdown``.
    """
    out: Dict[str, Dict[int, Dict[str, Any]]] = {k: {} for k in KINDS}
    for r in doc["results"]:
        if r.get("status") != "ok" or r.get("kind") not in KINDS or not _is_plain(r):
            continue
        out[r["kind"]][int(r["num_envs"])] = r
    return out


def ratios(doc: Dict[str, Any]) -> List[Dict[str, Any]]:
    """Per num_envs where rcpo-jax ran: its steps/s over Brax PPO's and over the limit's, and both
    compile times, each ``None`` where the other variant did not run in this file."""
    v = main_variants(doc)
    rows = []
    for n, rcpo in sorted(v["rcpo"].items()):
        ppo, limit = v["ppo"].get(n), v["limit"].get(n)
        rows.append(
            dict(
                num_envs=n,
                rcpo_steps_per_s=rcpo["steps_per_s"],
                vs_ppo=rcpo["steps_per_s"] / ppo["steps_per_s"] if ppo else None,
                vs_limit=rcpo["steps_per_s"] / limit["steps_per_s"] if limit else None,
                rcpo_compile_s=rcpo.get("compile_s"),
                ppo_compile_s=ppo.get("compile_s") if ppo else None,
            )
        )
    return rows


def _num(x, spec="{:,.0f}") -> str:
    return "-" if x is None else spec.format(x)


def _peak(r: Dict[str, Any]) -> str:
    b = (r.get("memory") or {}).get("peak_bytes_in_use")
    return "-" if b is None else f"{b / 2**30:.2f} GiB"


def markdown(docs: List[Dict[str, Any]]) -> str:
    """The results table, the ratio table and the extra variants, as Markdown text."""
    lines = [
        "| card | date | variant | num_envs | env steps/s | compile s | peak GPU mem | file |",
        "|---|---|---|---|---|---|---|---|",
    ]
    extras = []
    for doc in docs:
        card, date = _card(doc), str(doc.get("date_utc", ""))[:10]
        for r in doc["results"]:
            if r.get("kind") not in KINDS:
                continue
            if r.get("status") != "ok":
                extras.append(f"- {card}, {r['name']}: {r.get('status')} {r.get('note') or ''}".rstrip())
                continue
            label = LABELS[r["kind"]]
            if not _is_plain(r):
                label += f" ({r['name']})"
            lines.append(
                f"| {card} | {date} | {label} | {r['num_envs']} | {_num(r.get('steps_per_s'))} "
                f"| {_num(r.get('compile_s'), '{:.1f}')} | {_peak(r)} | {doc['_path']} |"
            )
    lines += [
        "",
        "| card | num_envs | rcpo-jax / Brax PPO | rcpo-jax / limit | compile s rcpo-jax vs Brax PPO |",
        "|---|---|---|---|---|",
    ]
    for doc in docs:
        for row in ratios(doc):
            vs_ppo = _against(row["vs_ppo"], TARGET_VS_PPO, row["num_envs"])
            vs_limit = _against(row["vs_limit"], TARGET_VS_LIMIT, row["num_envs"])
            lines.append(
                f"| {_card(doc)} | {row['num_envs']} | {vs_ppo} | {vs_limit} "
                f"| {_num(row['rcpo_compile_s'], '{:.1f}')} vs {_num(row['ppo_compile_s'], '{:.1f}')} |"
            )
    for doc in docs:
        bd = doc.get("breakdown")
        if bd:
            parts = ", ".join(f"{k[:-2].replace('_', ' ')} {v * 1e3:,.1f} ms" for k, v in bd.items())
            extras.append(f"- {_card(doc)}, train_step split at {doc.get('argv_train_envs')} envs: {parts}")
    if extras:
        lines += ["", "Other variants and ones that did not finish:", ""] + extras
    return "\n".join(lines) + "\n"


def plot(docs: List[Dict[str, Any]], path: str) -> None:
    """PNG of env steps/s against num_envs (log x): one line per kind and card."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2), dpi=120)
    ax = fig.add_subplot()
    markers = dict(limit="s", ppo="o", rcpo="^")
    for doc in docs:
        for kind, by_n in main_variants(doc).items():
            if not by_n:
                continue
            ns = sorted(by_n)
            ax.plot(
                ns,
                [by_n[n]["steps_per_s"] / 1e6 for n in ns],
                marker=markers[kind],
                label=f"{LABELS[kind]}, {_card(doc)}",
            )
    ax.set_xscale("log", base=2)
    ax.set_xlabel("num_envs")
    ax.set_ylabel("env steps/s (millions)")
    tasks = sorted({doc.get("env", "ant") for doc in docs})  # JSONs from before --env are Ant's
    ax.set_title(f"MJX {', '.join(tasks)}, torque cost: throughput")
    ax.grid(True, alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("files", nargs="+", help="throughput.json files")
    p.add_argument("--png", default="", help="write the throughput plot here")
    args = p.parse_args(argv)
    docs = [load(f) for f in args.files]
    sys.stdout.write(markdown(docs))
    if args.png:
        plot(docs, args.png)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
