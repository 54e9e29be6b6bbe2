"""Screen multiplier variants on the suite's hard members; prints solved/feasible per member."""
# Archived helper of the 2026-12-17 variant screening (docs/results.md, "Second round"); run from the repo root.
import sys, json, time
import pathlib; sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
from experiments import cmdp_suite as S
variants = json.loads(sys.argv[1])   # {"name": {overrides}}
members = sys.argv[2].split(",") if len(sys.argv) > 2 else ["risky_chain", "mars_rover", "random"]
keep_random = {"random_s6a3_scale1_seed1", "random_s6a3_scale100_seed2", "random_s6a3_scale0.01_seed3",
               "random_s6a3_scale0.01_seed12", "random_s6a3_scale1_seed4", "random_s6a3_scale0.01_seed0",
               "random_s6a2_scale100_seed17", "random_s6a2_scale100_seed20", "random_s6a2_scale1_seed16"}
inst = [i for i in S.random_instances() if i.name in keep_random]
import rcpo_jax.core.config as C
for name, ov in variants.items():
    ov = dict(ov); C.NORMALIZED_RATE_FRACTION = ov.pop("_fraction", 0.5)
    S.METHODS[name] = {"*": {"lambda_update": "normalized", **ov}}
    t = time.time(); rows = []
    for m in members:
        if m == "random":
            for g in [[i for i in inst if i.tables.num_actions == 3], [i for i in inst if i.tables.num_actions == 2]]:
                rows += S.train_random(name, g, 3, S.RANDOM_ITERATIONS)
        else:
            rows += S.NAMED[m](name, 3)
    print(f"== {name} {ov}: solved {sum(r['solved'] for r in rows)}/{len(rows)} feasible {sum(r['feasible'] for r in rows)}/{len(rows)} ({time.time()-t:.0f} s)", flush=True)
    for r in rows:
        print(f"   {r['member']:32s} {r['seed']} solved={int(r['solved'])} excess={r['cost_excess']:+.3f} gap={r['reward_gap']:+.3f} lam={r['final_lambda']:.4g}", flush=True)
