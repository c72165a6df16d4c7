"""Held-out decoded IoU of a TrainConfig variant, on generated users only.

    .venv/bin/python studies/latent_capacity.py users=2000 held=200 epochs=30 latent_dim=32

Generates USERS + HELD users (seed 0), trains on the first USERS with TrainConfig(**rest,
threads=1), infers codes for the held-out users (``latent.train.infer_codes``) and prints
one JSON line: held-out and training-embedding IoU on the 16^4 grid and times.
The line also holds the whole effective TrainConfig (``config``: the defaults change
between releases) and ``infer_start`` (rows without ``config`` used the defaults of their
release and the mean start). ``save=PATH`` also writes the trained model there (``LatentModel.save``). Any other
KEY=VALUE sets that TrainConfig field; ``coupled=0`` / ``coupled=1`` draws the users
without / with the generator's coupled joint limits (default: the generator's default).
Never uses real arms (choices are made on these).
"""
import sys, time, json
from dataclasses import asdict
import numpy as np
from reach_drake.population import GeneratorConfig, generate
from reach_drake.latent.train import TrainConfig, evaluate_heldout, train
from reach_drake.field import occupancy_grid
from reach_drake.envelopes import iou
args = dict(a.split("=") for a in sys.argv[1:])
users = int(args.pop("users", 2000)); held = int(args.pop("held", 200))
coupled = args.pop("coupled", None)
save = args.pop("save", None)
gcfg = GeneratorConfig() if coupled is None else GeneratorConfig(coupled_limits=bool(int(coupled)))
cfg = TrainConfig(population_size=users, threads=1, **{k: type(getattr(TrainConfig(), k))(v) for k, v in args.items()})
t = time.time()
pop = generate(users + held, seed=0, config=gcfg)
tr = type(pop)(params=pop.params[:users], conditions=pop.conditions[:users], severity=pop.severity[:users], seed=0, kind=pop.kind)
res = train(tr, cfg, progress=False)
tt = time.time() - t
held_pop = type(pop)(params=pop.params[users:], conditions=pop.conditions[users:], severity=pop.severity[users:], seed=0, kind=pop.kind)
heldout = evaluate_heldout(res.model, held_pop, threads=1)
if save:
    res.model.save(save)
tp = occupancy_grid(res.model.decode(res.model.codes[:200])); tt2 = occupancy_grid(tr.params[:200])
print(json.dumps({"args": sys.argv[1:], "config": asdict(cfg), "infer_start": "nearest", "heldout_iou": heldout["heldout_iou"], "train_iou": float(np.mean([iou(a, b) for a, b in zip(tp, tt2)])), "train_s": tt, "total_s": time.time() - t}), flush=True)
