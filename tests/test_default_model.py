"""The model shipped with the package."""

import json
from dataclasses import asdict

import numpy as np

from reach_drake.envelopes import count_islands_batch
from reach_drake.field import occupancy_grid
from reach_drake.latent import DEFAULT_CHECKPOINT, load_model
from reach_drake.latent.train import TrainConfig
from reach_drake.population import POPULATION_VERSION, GeneratorConfig


def test_shipped_model_loads_with_matching_metadata():
    assert DEFAULT_CHECKPOINT.is_file()
    assert DEFAULT_CHECKPOINT.stat().st_size <= 20e6
    m = load_model()
    # trained by `reach-drake train` with the defaults in the code
    assert m.metadata["config"] == asdict(TrainConfig())
    assert m.metadata["population"]["size"] == TrainConfig().population_size == m.num_embeddings
    assert m.metadata["population"]["seed"] == TrainConfig().population_seed
    assert m.latent_dim == TrainConfig().latent_dim
    # ... on the default generated population (so "in distribution" means its training
    # distribution): same generator settings and version, coupled limits included
    pop = m.metadata["population"]
    assert pop["generator"] == json.loads(json.dumps(asdict(GeneratorConfig())))
    assert pop["population_version"] == POPULATION_VERSION and pop["generator"]["coupled_limits"]
    assert m.metadata["anchor_sets"] == ["clinical", "biomechanical"]


def test_shipped_model_decodes_plausible_fields():
    m = load_model()
    idx = np.random.default_rng(0).choice(m.num_embeddings, 200, replace=False)
    occ = occupancy_grid(m.decode(m.codes[idx]))
    vol = occ.mean(axis=1)
    assert (vol > 0).mean() >= 0.95  # non-empty envelopes
    assert (count_islands_batch(occ) == 1).mean() >= 0.9  # one connected region
    assert np.percentile(vol, 90) > 5 * max(np.percentile(vol, 10), 1e-4)  # mild to severe
