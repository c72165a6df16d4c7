"""The occupancy cache of calibrate's IoU estimate: shared, atomic, self-repairing."""

import numpy as np
import pytest
import torch

from reach_drake.latent import Decoder, LatentModel, ParamCodec
from reach_drake.studies.calibrate import PosteriorOccupancy


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(1)
    codec = ParamCodec()
    return LatentModel(decoder=Decoder(codec.dim, hidden=32, blocks=1), codes=torch.randn(40, 16), codec=codec)


def estimator(model, path, lines, share_at=10):
    est = PosteriorOccupancy(model, n=8, cache_file=path, progress=False, log=lines.append)
    est.SHARE_AT = share_at
    return est


def test_a_second_process_loads_instead_of_computing(tiny_model, tmp_path):
    path = tmp_path / "cache" / "occ.npz"
    w = np.full(tiny_model.num_embeddings, 1.0 / tiny_model.num_embeddings)
    lines = []
    first = estimator(tiny_model, path, lines)
    occ = first.occupancy(w)
    assert first.evaluated == tiny_model.num_embeddings and path.is_file()  # shared at once
    assert not list(path.parent.glob(".*.tmp"))  # no temporary file left behind
    second = estimator(tiny_model, path, lines)
    np.testing.assert_array_equal(second.occupancy(w), occ)
    assert second.evaluated == 0 and not second.save()
    assert lines == []


@pytest.mark.parametrize("damage", ["truncate", "garbage", "other_shape"])
def test_a_damaged_cache_is_reported_once_and_recomputed(tiny_model, tmp_path, damage):
    path = tmp_path / "occ.npz"
    w = np.full(tiny_model.num_embeddings, 1.0 / tiny_model.num_embeddings)
    lines = []
    good = estimator(tiny_model, path, lines).occupancy(w)
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(b"\xff" * 100)
    else:
        np.savez(path, bits=np.zeros((3, 64), np.uint8), have=np.ones(3, bool), n=8)
    again = estimator(tiny_model, path, lines)
    np.testing.assert_array_equal(again.occupancy(w), good)
    again.save()
    assert again.evaluated == tiny_model.num_embeddings
    assert len(lines) == 1 and str(path) in lines[0] and "damaged" in lines[0], lines
    # rewritten whole: the next one loads it without a word
    third = estimator(tiny_model, path, lines)
    np.testing.assert_array_equal(third.occupancy(w), good)
    assert third.evaluated == 0 and len(lines) == 1


def test_small_computations_are_saved_at_the_end_merged(tiny_model, tmp_path):
    path = tmp_path / "occ.npz"
    lines = []
    a, b = estimator(tiny_model, path, lines, share_at=10**6), estimator(tiny_model, path, lines, share_at=10**6)
    wa = np.zeros(tiny_model.num_embeddings)
    wa[:3] = 1 / 3
    wb = np.zeros(tiny_model.num_embeddings)
    wb[5:7] = 0.5
    a.occupancy(wa)
    b.occupancy(wb)
    assert not path.exists()
    assert a.save() and b.save()
    c = estimator(tiny_model, path, lines)
    assert c._loaded == 5 and set(np.flatnonzero(c._have)) == {0, 1, 2, 5, 6}


def test_the_cache_is_keyed_by_the_decoded_embeddings(tiny_model, tmp_path):
    from reach_drake.studies.calibrate import occupancy_cache_file

    torch.manual_seed(2)
    codec = ParamCodec()
    other = LatentModel(decoder=Decoder(codec.dim, hidden=32, blocks=1), codes=torch.randn(40, 16), codec=codec)
    a = PosteriorOccupancy(tiny_model, n=8, cache_dir=tmp_path, progress=False)
    b = PosteriorOccupancy(other, n=8, cache_dir=tmp_path, progress=False)
    assert a.cache_file.parent == tmp_path and a.cache_file != b.cache_file
    assert a.cache_file == occupancy_cache_file(tiny_model.decode(), n=8, root=tmp_path)
    assert PosteriorOccupancy(tiny_model, n=16, cache_dir=tmp_path, progress=False).cache_file != a.cache_file
    # a model with fewer embeddings (e.g. a test's small bank) never shares a file with it
    fewer = LatentModel(decoder=tiny_model.decoder, codes=tiny_model.codes[:10], codec=tiny_model.codec)
    assert PosteriorOccupancy(fewer, n=8, cache_dir=tmp_path, progress=False).cache_file != a.cache_file


def test_the_cache_key_changes_with_the_field_mathematics(tiny_model, tmp_path, monkeypatch):
    import reach_drake.field as field
    from reach_drake.studies.calibrate import occupancy_cache_file

    before = occupancy_cache_file(tiny_model.decode(), n=8, root=tmp_path)
    monkeypatch.setattr(field, "FIELD_MATH_VERSION", field.FIELD_MATH_VERSION + 1)
    assert occupancy_cache_file(tiny_model.decode(), n=8, root=tmp_path) != before


class _Decoded:
    """What PosteriorOccupancy needs of a model, without torch (children are forked)."""

    def __init__(self, model):
        self.params, self.num_embeddings = model.decode(), model.num_embeddings

    def decode(self):
        return self.params


def _worker(model, path, barrier, queue):
    import time as _time

    est = estimator(model, path, [])
    compute = est._compute

    def slow_compute(missing):  # long enough for the other process to want the same
        _time.sleep(1.0)
        compute(missing)

    est._compute = slow_compute
    barrier.wait()  # both have looked at the (missing) cache file
    est.occupancy(np.full(model.num_embeddings, 1.0 / model.num_embeddings))
    queue.put(est.evaluated)


def test_two_processes_compute_the_cache_once(tiny_model, tmp_path):
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    path = tmp_path / "occ.npz"
    decoded = _Decoded(tiny_model)
    procs = [ctx.Process(target=_worker, args=(decoded, path, barrier, queue)) for _ in range(2)]
    for p in procs:
        p.start()
    try:
        evaluated = sorted(queue.get(timeout=60) for _ in procs)
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
    assert evaluated == [0, tiny_model.num_embeddings]  # one computed, the other loaded
