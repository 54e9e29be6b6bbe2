"""Exact cost/reward of the policy every few iterations for chosen random members (default rule)."""
# Archived helper of the 2026-12-17 variant screening (docs/results.md, "Second round"); run from the repo root.
import sys, json, numpy as np, jax, jax.numpy as jnp
import pathlib; sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
from experiments import cmdp_suite as S
from envs import finite_cmdp
from rcpo_jax.core.train import make_trainer

names = sys.argv[1].split(",")
overrides = json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
seeds = 3
insts = [i for i in S.random_instances() if i.name in names]
cont = insts[0].tables.num_actions == 2
env_class = finite_cmdp.MixtureActionCMDP if cont else finite_cmdp.FiniteCMDP
cfg = S.random_config("normalized", S.RANDOM_ITERATIONS).replace(**overrides)
tables = jax.tree.map(lambda *x: jnp.asarray(np.stack(x), jnp.float32), *[i.tables for i in insts])
tables = jax.tree.map(lambda x: jnp.repeat(x, seeds, axis=0), tables)
limits = jnp.repeat(jnp.asarray([i.cost_limit for i in insts], jnp.float32), seeds)
keys = jnp.stack([jax.random.PRNGKey(s) for _ in insts for s in range(seeds)])
EVERY = 20
def run(t, a, k):
    tr = make_trainer(cfg, env=env_class(t))
    st = tr.init(k, cost_limit=a)
    def chunk(s, _):
        s, m = jax.lax.scan(lambda s, _: tr.train_step(s), s, None, length=EVERY)
        return s, (s.actor_params, m["lagrange_multiplier"][-1], m["episode_cost"])
    _, out = jax.lax.scan(chunk, st, None, length=cfg.num_iterations // EVERY)
    return out
params, lam, est = jax.jit(jax.vmap(run))(tables, limits, keys)
tr = make_trainer(cfg, env=env_class(finite_cmdp.as_device_tables(insts[0].tables)))
obs = jnp.eye(insts[0].tables.num_states)
def pol(p):
    o = tr.networks.actor.apply(p, obs)
    if not cont: return jax.nn.softmax(o, -1)
    d = tr.networks.distribution.create_dist(o); return jnp.concatenate([d.loc, d.scale], -1)
P = np.asarray(jax.vmap(jax.vmap(pol))(params), np.float64)
for n in range(P.shape[0]):
    inst = insts[n // seeds]
    lo, hi = inst.optimum.get("min_cost", None), None
    line = []
    for c in range(P.shape[1]):
        p = P[n, c]
        if cont: p = finite_cmdp.mixture_base_probabilities(p[:, 0], p[:, 1])
        r, co = finite_cmdp.policy_values(inst.tables, S.DISCOUNT, p)
        v = finite_cmdp.score(r, co, inst.optimum, inst.cost_limit)
        line.append((c, round(float(v["cost_excess"]), 3), round(float(v["reward_gap"]), 3), round(float(lam[n, c]), 4), round(float(np.nanmean(est[n, c])), 4)))
    print(inst.name, n % seeds, "alpha", inst.cost_limit)
    print("  excess:", [l[1] for l in line[-12:]])
    print("  gap   :", [l[2] for l in line[-12:]])
    print("  lam   :", [l[3] for l in line[-12:]])
    print("  est   :", [l[4] for l in line[-12:]])
