import sys, json
# Archived helper of the 2026-12-17 variant screening (docs/results.md, "Second round"); run from the repo root.
import pathlib; sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
from experiments import cmdp_suite as S
import rcpo_jax.core.config as C
name = sys.argv[1]; ov = json.loads(sys.argv[2]); ov = dict(ov)
C.NORMALIZED_RATE_FRACTION = ov.pop("_fraction", 0.5)
S.METHODS[name] = {"*": {"lambda_update": "normalized", **ov}}
out = f"suite_{name}.json"
rows = S.run_suite([name], ["bandit", "risky_chain", "mars_rover", "random"], 3,
                   save=lambda rows: json.dump(rows, open(out, "w")))
print(S.summary_table(rows) if hasattr(S, "summary_table") else "")
print("solved", sum(r["solved"] for r in rows), "/", len(rows), "feasible", sum(r["feasible"] for r in rows))
