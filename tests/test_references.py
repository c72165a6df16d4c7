"""Tests of reach_drake.references: real-envelope fits as the belief's reference users."""

import os

import numpy as np
import pytest

from reach_drake.envelopes import largest_island_fraction
from reach_drake.field import FieldParams, default_structure, evaluate, occupancy_grid
from reach_drake.references import (
    Reference,
    load_references,
    own_subjects,
    own_subjects_in_folder,
    perturb,
    perturb_with,
    prior_logits,
    reference_bank,
    save_references,
)
from reach_drake.space import SPACE


def _field(seed: int = 0) -> FieldParams:
    rng = np.random.default_rng(seed)
    pairs, signs = default_structure(5, 3)
    k = len(signs)
    lo = SPACE.lower + 0.2 * SPACE.span
    up = SPACE.upper - 0.25 * SPACE.span
    mid = (lo + up) / 2
    return FieldParams(
        lower=lo, upper=up, weights=np.ones(4),
        centers=mid[pairs] + rng.normal(0, 0.3, (k, 2)), scales=0.3 + 0.3 * rng.random((k, 2)),
        rotations=rng.uniform(-1, 1, k), amplitudes=0.1 * rng.random(k), signs=signs, pairs=pairs)


def _refs() -> list[Reference]:
    return [Reference("A_healthy", "A", _field(0), 0.95), Reference("A_impaired", "A", _field(1), 0.9),
            Reference("B_healthy", "B", _field(2), 0.97)]


def test_perturb_maps_the_whole_field():
    p = _field()
    q = SPACE.lower + np.random.default_rng(3).random((2000, 4)) * SPACE.span
    same = perturb(p, 2, np.random.default_rng(0), shift_deg=0.0, stretch_sigma=0.0)
    np.testing.assert_allclose(evaluate(same[1], q), evaluate(p, q), atol=1e-12)
    # a pure shift (nothing clipped: the box is well inside Q) translates the field
    moved = perturb(p, 1, np.random.default_rng(1), shift_deg=3.0, stretch_sigma=0.0)[0]
    d = (moved.lower + moved.upper) / 2 - (p.lower + p.upper) / 2
    assert np.abs(d).max() > 1e-3
    np.testing.assert_allclose(evaluate(moved, q + d), evaluate(p, q), atol=1e-9)
    # a stretch scales the box about its centre and keeps every primitive a valid Gaussian
    wide = perturb(p, 50, np.random.default_rng(2), shift_deg=0.0, stretch_sigma=0.2)
    ratio = (wide.upper - wide.lower) / (p.upper - p.lower)
    assert ratio.std() > 0.05
    inside = np.all((wide.lower > SPACE.lower) & (wide.upper < SPACE.upper), axis=1)
    assert inside.sum() > 10  # the sides of these were not clipped into Q
    np.testing.assert_allclose((wide.upper + wide.lower)[inside] / 2,
                               np.broadcast_to((p.upper + p.lower) / 2, (inside.sum(), 4)))
    assert np.all(wide.scales > 0)
    # ... and maps every primitive exactly: h'(c + s (q - c)) = h(q), h = field - box
    k = int(np.flatnonzero(inside)[0])
    c = (p.upper + p.lower) / 2
    qk = c + ratio[k] * (q - c)

    def prims(f, x):
        return evaluate(f, x) - evaluate(FieldParams.box(f.lower, f.upper, f.weights, alpha=f.alpha), x)
    np.testing.assert_allclose(prims(wide[k], qk), prims(p, q), atol=1e-9)
    with pytest.raises(ValueError, match="single field"):
        perturb(wide, 2, np.random.default_rng(0))


def test_perturb_with_is_perturbs_map_at_given_draws():
    p = _field()
    rng = np.random.default_rng(5)
    d, st, b = rng.normal(0, 0.1, (3, 4)), np.exp(rng.normal(0, 0.1, (3, 4))), rng.normal(0, 0.2, (3, 1))
    got = perturb_with(p, d, st, b)

    class Draws:  # hands perturb the draws above, in its order (shifts, log-stretches, levels)
        def __init__(self):
            self.z = [d, np.log(st), b]

        def normal(self, mean, sd, shape):
            return self.z.pop(0).reshape(shape)
    want = perturb(p, 3, Draws(), level_deg=1.0)
    for k in ("lower", "upper", "centers", "scales", "rotations"):
        np.testing.assert_allclose(getattr(got, k), getattr(want, k), rtol=0, atol=1e-12)
    # no level: the same copies as a level of 0
    np.testing.assert_array_equal(perturb_with(p, d, st).lower, perturb_with(p, d, st, np.zeros((3, 1))).lower)
    with pytest.raises(ValueError, match=r"\(n, 4\)"):
        perturb_with(p, d[:, :3], st)
    with pytest.raises(ValueError, match="stretches > 0"):
        perturb_with(p, d, -st)
    with pytest.raises(ValueError, match="one level per copy"):
        perturb_with(p, d, st, b[:2])


def test_reference_bank_leaves_subjects_out_and_keeps_one_piece():
    refs = _refs()
    bank, names = reference_bank(refs, 12, seed=4)
    assert len(names) == 36 and bank.batch_shape == (36,)
    assert names[:12] == ["A_healthy"] * 12 and names[-12:] == ["B_healthy"] * 12
    np.testing.assert_array_equal(bank[0].lower, refs[0].params.lower)  # the fit itself first
    occ = occupancy_grid(bank)
    assert np.all(occ.mean(axis=1) >= 0.002)
    assert all(largest_island_fraction(o) >= 0.99 for o in occ)
    only_b, names_b = reference_bank(refs, 12, seed=4, exclude_subjects={"A"})
    assert set(names_b) == {"B_healthy"}
    np.testing.assert_array_equal(only_b.lower, bank[24:].lower)  # independent of exclusions
    again, _ = reference_bank(refs, 12, seed=4)
    np.testing.assert_array_equal(again.centers, bank.centers)
    with pytest.raises(ValueError, match="every reference is excluded"):
        reference_bank(refs, 12, exclude_subjects={"A", "B"})
    with pytest.raises(ValueError, match="per_reference"):
        reference_bank(refs, 0)


def test_largest_island_fraction():
    occ = np.zeros((2, 16, 16, 16, 16), dtype=bool)
    occ[0, 2:6, 2:6, 2:6, 2:6] = True  # 256 cells
    occ[1] = occ[0]
    occ[1, 10, 10, 10, 10] = True  # a stray cell
    assert largest_island_fraction(occ[0]) == 1.0
    assert largest_island_fraction(occ[1].reshape(-1)) == pytest.approx(256 / 257)
    assert largest_island_fraction(np.zeros(16**4, bool)) == 0.0


def test_save_load_round_trip(tmp_path):
    refs = _refs()
    path = tmp_path / "refs.npz"
    save_references(refs, path)
    back = load_references(path)
    assert [r.name for r in back] == [r.name for r in refs]
    assert [r.subject for r in back] == ["A", "A", "B"]
    np.testing.assert_array_equal(back[2].params.centers, refs[2].params.centers)
    assert [r.fingerprint for r in back] == ["", "", ""]
    assert [r.reading for r in back] == ["by_name"] * 3  # the default
    marked = [Reference(r.name, r.subject, r.params, r.fit_iou, f"fp{i}", ("by_name", "toolbox")[i % 2])
              for i, r in enumerate(refs)]
    save_references(marked, path)
    assert [r.fingerprint for r in load_references(path)] == ["fp0", "fp1", "fp2"]
    assert [r.reading for r in load_references(path)] == ["by_name", "toolbox", "by_name"]
    bad_reading = [Reference(r.name, r.subject, r.params, r.fit_iou, "", "sideways") for r in refs]
    save_references(bad_reading, tmp_path / "sideways.npz")
    with pytest.raises(ValueError, match="sideways"):
        load_references(tmp_path / "sideways.npz")
    with pytest.raises(FileNotFoundError, match="not found"):
        load_references(tmp_path / "missing.npz")
    np.savez(tmp_path / "bad.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a references file"):
        load_references(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="no references"):
        save_references([], path)


def test_shipped_references_fit_the_shared_arms(data_dir):
    refs = load_references()
    assert len(refs) == 8 and {r.subject for r in refs} == {"Subject0", "Subject1"}
    assert all(r.fit_iou > 0.9 for r in refs)
    # the shipped fits are of the shared recordings, each read by name and through the
    # toolbox's convention, the by-name ones first (their perturbations keep their indices)
    from reach_drake.envelopes import load_learning_rom_dir

    names = sorted(r.name for r in load_learning_rom_dir(data_dir))
    assert [r.reading for r in refs] == ["by_name"] * 4 + ["toolbox"] * 4
    assert [r.name for r in refs] == names + [f"{n}:toolbox" for n in names]
    q = SPACE.lower + np.random.default_rng(0).random((4000, 4)) * SPACE.span
    for r in refs:  # the fitted boxes are joint limits inside Q
        assert np.all(r.params.lower >= SPACE.lower) and np.all(r.params.upper <= SPACE.upper)
        # distance-like fields (REFERENCE_DISTANCE_WEIGHT): a plain fit gives ~7 rad here
        assert np.median(np.abs(evaluate(r.params, q))) < 2.0


def test_prior_logits_give_the_references_their_share():
    from scipy.special import logsumexp

    l = prior_logits(1000, 40, 0.5)
    assert l.shape == (1040,)
    assert np.exp(logsumexp(l[1000:])) == pytest.approx(0.5)
    assert np.exp(logsumexp(l)) == pytest.approx(1.0)
    assert np.ptp(l[:1000]) == 0 and np.ptp(l[1000:]) == 0  # even within each group
    assert l[1000] - l[0] == pytest.approx(np.log(1000 / 40))
    assert not prior_logits(1000, 40).any()  # None: every member equally likely
    assert not prior_logits(1000, 0, 0.3).any()  # no references: nothing to share
    for bad in (0.0, 1.0, -0.2, 1.5):
        with pytest.raises(ValueError, match=repr(bad)):
            prior_logits(1000, 40, bad)


def test_own_subjects_by_recording_and_by_name_within_the_references_dataset():
    """Leave-one-subject-out recognises the person by data, not by name alone."""
    refs = [Reference("A_healthy", "Subject0", _field(0), 0.95, "a1"),
            Reference("A_impaired", "Subject0", _field(1), 0.9, "a2"),
            Reference("B_healthy", "Subject1", _field(2), 0.97, "b1")]
    # the participant's recording is one the references were fitted from: that person's
    # arms go, whatever the participant's file is called now
    assert own_subjects(refs, "Subject0", ["a1"], ["a1", "b1"]) == {"Subject0"}
    assert own_subjects(refs, "Renamed7", ["a1"], ["a1"]) == {"Subject0", "Renamed7"}
    # another recording of Subject0 in the references' dataset (the folder holds one of
    # their recordings): left out by name
    assert own_subjects(refs, "Subject0", ["new"], ["new", "b1"]) == {"Subject0"}
    # another lab's Subject0 (none of its folder's recordings is a reference's): kept
    assert own_subjects(refs, "Subject0", ["x"], ["x", "y"]) == set()
    assert own_subjects(refs, None, ["a1"], ["a1"]) == set()  # a generated user
    # references without fingerprints (older files) fall back to the name
    old = [Reference(r.name, r.subject, r.params, r.fit_iou) for r in refs]
    assert own_subjects(old, "Subject0", ["x"], ["x"]) == {"Subject0"}


def test_shipped_references_know_their_recordings(data_dir, tmp_path):
    """The shipped references carry the shared recordings' fingerprints (so the shared
    arms never see their own fits), and a renamed copy is still recognised while another
    lab's recording under a shared subject's name is not."""
    import scipy.io

    from reach_drake.envelopes import folder_fingerprints, load_learning_rom, load_learning_rom_dir

    from reach_drake.conventions import converted_fingerprint, recording_in_chain

    recs = load_learning_rom_dir(data_dir)
    refs = load_references()
    by_name = [r for r in refs if r.reading == "by_name"]
    assert {r.name: r.fingerprint for r in by_name} == {r.name: r.fingerprint for r in recs}
    # a converted reference carries the fingerprint of the converted file
    # (studies/toolbox_convention.py --write-dir): a folder of them leaves its person out too
    assert {r.name: r.fingerprint for r in refs if r.reading == "toolbox"} == {
        f"{r.name}:toolbox": converted_fingerprint(recording_in_chain(r)[0]) for r in recs}
    assert len({r.fingerprint for r in recs}) == 4 and len({r.fingerprint for r in refs}) == 8
    for r in recs:  # the shared folder: a person's other arm is left out as before
        assert own_subjects_in_folder(refs, recs, r.subject) == {r.subject}
    src = data_dir / "ROM_Subject0_healthyR_Active.mat"
    raw = scipy.io.loadmat(src)["ROM_Subject0_healthyR_Active"]
    lab = tmp_path / "lab"
    lab.mkdir()
    scipy.io.savemat(lab / "ROM_Subject0_healthyR_Active.mat", {"ROM_Subject0_healthyR_Active": raw + 1.0})
    scipy.io.savemat(lab / "ROM_Subject3_impairedL_Active.mat", {"ROM_Subject3_impairedL_Active": raw})
    (lab / "ROM_Subject9_healthyR_Active.mat").write_text("not a recording")  # skipped
    other = load_learning_rom(lab / "ROM_Subject0_healthyR_Active.mat")
    copy = load_learning_rom(lab / "ROM_Subject3_impairedL_Active.mat")
    assert copy.fingerprint == recs[0].fingerprint != other.fingerprint
    assert folder_fingerprints(lab) == [other.fingerprint, copy.fingerprint]
    # a file rewritten in place is read again (the cache is keyed by size and mtime)
    path = lab / "ROM_Subject0_healthyR_Active.mat"
    scipy.io.savemat(path, {"ROM_Subject0_healthyR_Active": raw + 2.0})
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    rewritten = load_learning_rom(path).fingerprint
    assert rewritten != other.fingerprint
    assert folder_fingerprints(lab) == [rewritten, copy.fingerprint]
    assert own_subjects(refs, "Subject0", [other.fingerprint], [other.fingerprint]) == set()
    assert own_subjects(refs, "Subject3", [copy.fingerprint], [copy.fingerprint]) == {"Subject0", "Subject3"}


def test_level_shift_moves_the_whole_boundary_by_b():
    """perturb's level_deg adds one constant b ~ N(0, level_deg) per copy to the field
    (the box sides move by b and b / w_j), on top of the same shift and stretch; with
    level_deg = 0 the copies are the earlier ones."""
    field = _field(3)
    q = SPACE.lower + np.random.default_rng(1).random((300, 4)) * SPACE.span
    plain = perturb(field, 64, np.random.default_rng(7), shift_deg=1.0, stretch_sigma=0.02)
    same = perturb(field, 64, np.random.default_rng(7), shift_deg=1.0, stretch_sigma=0.02, level_deg=0.0)
    np.testing.assert_array_equal(plain.lower, same.lower)
    moved = perturb(field, 64, np.random.default_rng(7), shift_deg=1.0, stretch_sigma=0.02, level_deg=10.0)
    diff = evaluate(moved, q) - evaluate(plain, q)  # (64, 300)
    inside = np.all(moved.lower > SPACE.lower, axis=1) & np.all(moved.upper < SPACE.upper, axis=1)
    assert inside.sum() >= 50  # most copies' boxes stay inside Q (no clipping)
    b = diff[inside, 0]
    np.testing.assert_allclose(diff[inside], b[:, None] * np.ones(q.shape[0]), atol=1e-9)
    assert 0.5 * np.deg2rad(10.0) < b.std() < 1.5 * np.deg2rad(10.0) and (b > 0).any() and (b < 0).any()
    np.testing.assert_array_equal(moved.centers, plain.centers)  # the pattern itself is not moved
    with pytest.raises(ValueError, match="level_deg"):
        perturb(field, 2, np.random.default_rng(0), level_deg=-1.0)


def test_with_references_key_names_only_the_subjects_the_bank_lacks():
    """Two participants whose banks are equal get the same key: excluding a name that no
    reference carries (the participant's own SubjectN in another dataset) changes nothing."""
    from reach_drake.latent import load_model
    from reach_drake.references import with_references

    model = load_model(None)
    plain = with_references(model, per_reference=2)
    other = with_references(model, per_reference=2, exclude_subjects=["Subject7"])
    assert other.key == plain.key and other.num_embeddings == plain.num_embeddings
    np.testing.assert_array_equal(other.decode().lower, plain.decode().lower)
    s0 = with_references(model, per_reference=2, exclude_subjects=["Subject0", "Subject7"])
    assert s0.key != plain.key and s0.key.endswith("Subject0_level12")
    # Subject0's two arms in both readings, 2 members each
    assert s0.num_embeddings == plain.num_embeddings - 8


def test_with_references_draws_each_bank_once_per_process(monkeypatch):
    """A study's sessions with the same bank reuse its draw (about 10 s for the shipped
    references); another bank is drawn anew, and the cache is bounded."""
    import reach_drake.references as references
    from reach_drake.latent import load_model

    calls = []
    real = references.reference_bank

    def counting(*a, **k):
        calls.append(k.get("exclude_subjects"))
        return real(*a, **k)
    monkeypatch.setattr(references, "reference_bank", counting)
    monkeypatch.setattr(references, "_BANKS", {})
    model = load_model(None)
    first = references.with_references(model, per_reference=3)
    again = references.with_references(model, per_reference=3, exclude_subjects=["Subject7"])  # the same bank
    assert len(calls) == 1 and again.key == first.key
    np.testing.assert_array_equal(again.decode().centers, first.decode().centers)
    references.with_references(model, per_reference=3, exclude_subjects=["Subject1"])
    assert calls == [[], ["Subject1"]]
    for n in (4, 5, 6, 7):
        references.with_references(model, per_reference=n)
    assert len(references._BANKS) == 4
