"""Scenario YAML loading (errors name the file and the key) and build_diagram.

The models parse offline by construction (build_diagram's Parser drops the remote
drake_models package); DRAKE_ALLOW_NETWORK is unset here because Drake 1.51's Parser
constructor refuses to run under ``none`` (see tests/test_panda.py).
"""

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from pydrake.common.yaml import yaml_dump_typed
from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.analysis import SimulatorConfig

from reach_drake.latent import Decoder, LatentModel, ParamCodec
from reach_drake.scenario import (
    DEFAULT_SCENARIO_FILE,
    Scenario,
    ScenarioError,
    build_diagram,
    load_scenario,
    make_participant,
    make_simulator,
    presentable_mask,
)
from reach_drake.results import UserError
from reach_drake.studies.calibrate import parse_participant
from reach_drake.systems.panda import PandaControllerConfig

REAL_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "learning_rom"
if not REAL_DATA.is_dir() and Path("/work/shared/data/learning_rom").is_dir():  # a worktree
    REAL_DATA = Path("/work/shared/data/learning_rom")


@pytest.fixture(autouse=True)
def network_unrestricted(monkeypatch):
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


@pytest.fixture(scope="module")
def tiny_model():
    """An untrained decoder over 30 random codes: enough to build and run a Diagram."""
    torch.manual_seed(0)
    codec = ParamCodec()
    return LatentModel(decoder=Decoder(codec.dim, hidden=32, blocks=1), codes=torch.randn(30, 16), codec=codec)


def test_shipped_yaml_loads_typed_with_drake_configs():
    scenario = load_scenario(filename=DEFAULT_SCENARIO_FILE)
    assert isinstance(scenario.plant_config, MultibodyPlantConfig)
    assert isinstance(scenario.simulator_config, SimulatorConfig)
    assert isinstance(scenario.panda, PandaControllerConfig)
    assert scenario.plant_config.time_step == pytest.approx(0.004)
    assert scenario.plant_config.discrete_contact_approximation == "lagged"  # not deprecated TAMSI
    assert scenario.session.num_queries == 20 and scenario.model is None
    # The file states the defaults (so editing a default without the file shows up here).
    defaults = Scenario()
    for name in ("participant", "sensor", "belief", "references", "pool", "session", "visualization"):
        assert getattr(scenario, name) == getattr(defaults, name), name


def test_overrides_merge_over_defaults():
    scenario = load_scenario(data="""
session: {num_queries: 5, target_offset: [0.0, 0.0, 0.01]}
plant_config: {time_step: 4.0e-3}
panda: {speed_fraction: 0.5}
belief: {delta: null}
model: /tmp/some.pt
""")
    assert scenario.session.num_queries == 5 and scenario.session.tolerance_deg == 3.0
    assert scenario.session.target_offset == [0.0, 0.0, 0.01]
    assert scenario.panda.speed_fraction == 0.5 and scenario.panda.kp == PandaControllerConfig().kp
    assert scenario.belief.delta is None and scenario.model == "/tmp/some.pt"
    assert scenario.plant_config.discrete_contact_approximation == "lagged"  # default kept


@pytest.mark.parametrize("text, message", [
    ("participant: {sorce: ood}", r"unknown key 'participant\.sorce'.*source"),
    ("sesion: {num_queries: 3}", r"unknown key 'sesion'.*session"),
    ("plant_config: {time_stepp: 0.004}", r"unknown key 'plant_config\.time_stepp'.*time_step"),
    ("panda: {kpp: 3}", r"unknown key 'panda\.kpp'"),
    ("session: {num_queries: many}", r"session\.num_queries: .*'many'"),
    ("session: {num_queries: 2.5}", r"session\.num_queries: Expected a int value"),
    ("plant_config: {time_step: fast}", r"plant_config\.time_step: .*'fast'"),
    ("visualization: {record: 1}", r"visualization\.record: Expected a bool value"),
    ("session: {target_offset: [0, zero, 0]}", r"session\.target_offset: .*'zero'"),
    ("model: 3", r"model: Expected a str value"),
    ("participant: 7", r"participant must be a mapping"),
    ("[1, 2]", r"the scenario must be a mapping"),
    ("participant: {source: nobody}", r"participant\.source must be one of"),
    ("belief: {eta: 2.0}", r"belief: eta must be in"),
    ("plant_config: {discrete_contact_approximation: fastest}",
     r"plant_config\.discrete_contact_approximation must be one of"),
    ("plant_config: {discrete_contact_approximation: tamsi}",
     r"plant_config\.discrete_contact_approximation must be one of"),
])
def test_errors_name_the_key(text, message):
    with pytest.raises(ScenarioError, match=message) as e:
        load_scenario(data=text)
    assert isinstance(e.value, UserError) and isinstance(e.value, ValueError)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("value", [0, -1])
def test_num_queries_has_one_rule(value):
    with pytest.raises(ScenarioError, match=rf"num_queries must be an integer >= 1; got {value}$"):
        load_scenario(data=f"session: {{num_queries: {value}}}")


def test_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="scenario file not found: .*missing.yaml"):
        load_scenario(filename=tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("sensor:\n  rate: thirty\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: sensor\.rate: .*'thirty'"):
        load_scenario(filename=bad)
    syntax = tmp_path / "syntax.yaml"
    syntax.write_text("session:\n  num_queries: [3\n")
    with pytest.raises(ScenarioError, match=r"syntax\.yaml: not valid YAML at line \d+, column \d+"):
        load_scenario(filename=syntax)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x01scenario")
    with pytest.raises(ScenarioError, match=r"binary\.yaml: not a text \(UTF-8\) YAML file"):
        load_scenario(filename=binary)


def test_an_empty_file_is_all_defaults(tmp_path):
    for text in ("", "# only a comment\n", "\n\n"):
        empty = tmp_path / "empty.yaml"
        empty.write_text(text)
        # (Drake's config structs have no ==: compare their YAML)
        assert yaml_dump_typed(load_scenario(filename=empty)) == yaml_dump_typed(Scenario())


def test_relative_paths_resolve_against_the_scenario_folder(tmp_path):
    folder = tmp_path / "scenarios"
    folder.mkdir()
    (folder / "s.yaml").write_text(
        "model: ckpt/m.pt\nparticipant: {data_dir: ../rom}\nreferences: {file: /abs/refs.npz}\n")
    scenario = load_scenario(filename=folder / "s.yaml")
    assert scenario.model == str(folder.resolve() / "ckpt/m.pt")
    assert Path(scenario.participant.data_dir).resolve() == (tmp_path / "rom").resolve()
    assert scenario.references.file == "/abs/refs.npz"
    # YAML text has no folder: paths stay as written (relative to the working directory)
    assert load_scenario(data="model: ckpt/m.pt").model == "ckpt/m.pt"


def test_panda_settings_are_panda_controller_configs():
    scenario = load_scenario(data="panda: {kp: 50.0}")
    assert isinstance(scenario.panda, PandaControllerConfig) and scenario.panda.kp == 50.0
    assert scenario.panda.kd == PandaControllerConfig().kd
    with pytest.raises(ScenarioError, match="panda: .*speed_fraction"):
        load_scenario(data="panda: {speed_fraction: 2.0}")


def test_yaml_dataclasses_carry_real_types():
    """yaml_load_typed reads dataclasses.fields(...).type: a string annotation (a module
    with ``from __future__ import annotations``) would break loading."""
    seen, todo = set(), [Scenario]
    while todo:
        cls = todo.pop()
        seen.add(cls)
        for f in dataclasses.fields(cls):
            assert not isinstance(f.type, str), f"{cls.__qualname__}.{f.name}: {f.type!r}"
            if dataclasses.is_dataclass(f.type) and f.type not in seen:
                todo.append(f.type)
    assert PandaControllerConfig in seen and len(seen) >= 9


def _calibrate(*args, cwd):
    env = {k: v for k, v in os.environ.items() if k != "DRAKE_ALLOW_NETWORK"}
    return subprocess.run([sys.executable, "-m", "reach_drake.cli", "calibrate", *args],
                          capture_output=True, text=True, cwd=cwd, env=env, timeout=300)


@pytest.mark.parametrize("content, expected", [
    (b"sesion: {num_queries: 3}\n", "unknown key 'sesion'"),
    (b"session:\n  num_queries: [3\n", "not valid YAML at line"),
    (b"\xff\xfe\x00binary", "not a text (UTF-8) YAML file"),
    (b"session: {num_queries: 0}\n", "num_queries must be an integer >= 1; got 0"),
    (b"session: {num_queries: -1}\n", "num_queries must be an integer >= 1; got -1"),
])
def test_cli_reports_a_bad_scenario_in_one_line(tmp_path, content, expected):
    bad = tmp_path / "bad scenario.yaml"
    bad.write_bytes(content)
    done = _calibrate("--scenario", str(bad), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith(f"reach-drake calibrate: error: {bad}: ") and expected in lines[0], lines


def test_cli_reports_a_missing_scenario_and_bad_queries(tmp_path):
    done = _calibrate("--scenario", "nowhere.yaml", "--out", "out", cwd=tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == "reach-drake calibrate: error: scenario file not found: nowhere.yaml"
    done = _calibrate("--queries", "0", "--out", "out", cwd=tmp_path)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "--queries 0: " in done.stderr and "num_queries must be an integer >= 1; got 0" in done.stderr


def test_participant_specs_and_sources():
    config = Scenario().participant
    assert parse_participant("ood:3", config).source == "ood"
    assert parse_participant("ood:3", config).index == 3
    assert parse_participant("real:ROM_Subject1_impairedR_Active", config).envelope == "ROM_Subject1_impairedR_Active"
    by_file = parse_participant("real:/data/lab B/ROM_P07_impairedL_Active.mat", config)
    assert (by_file.source, by_file.envelope, by_file.data_dir) == ("real", "ROM_P07_impairedL_Active", "/data/lab B")
    for bad in ("ood:x", "population:-1", "robot:1", "real:"):
        with pytest.raises(ValueError, match="--participant"):
            parse_participant(bad, config)
    profile, about = make_participant(dataclasses.replace(config, index=2, strength_scale=0.5))
    assert about["index"] == 2 and about["condition"]
    np.testing.assert_allclose(profile.strength.upper, 0.5 * profile.strength.positive)


@pytest.mark.skipif(not REAL_DATA.is_dir(), reason="learning-rom data not present")
def test_real_participant_from_learning_rom():
    config = dataclasses.replace(Scenario().participant, source="real", data_dir=str(REAL_DATA),
                                 envelope="ROM_Subject0_impairedR_Active")
    profile, about = make_participant(config)
    assert about["envelope"] == "ROM_Subject0_impairedR_Active"
    assert profile.envelope(np.deg2rad([[20.0, 60.0, 0.0, 90.0]])).shape == (1,)


@pytest.mark.skipif(not REAL_DATA.is_dir(), reason="learning-rom data not present")
def test_default_data_dir_search(tmp_path, monkeypatch):
    from reach_drake import envelopes

    monkeypatch.setenv(envelopes.DATA_DIR_ENV, str(tmp_path / "rom"))
    assert envelopes.default_data_dir() == tmp_path / "rom"
    monkeypatch.delenv(envelopes.DATA_DIR_ENV)
    (tmp_path / "shared" / "data" / "learning_rom").mkdir(parents=True)
    (tmp_path / "repo").mkdir()
    monkeypatch.chdir(tmp_path / "repo")  # the repository's layout: ../shared beside it
    assert envelopes.default_data_dir() == envelopes.DEFAULT_DATA_DIR
    assert envelopes.default_data_dir().resolve() == (tmp_path / "shared/data/learning_rom").resolve()


def test_a_missing_data_dir_or_recording_is_a_one_line_error(tmp_path):
    config = dataclasses.replace(Scenario().participant, source="real", data_dir=str(tmp_path / "none"))
    with pytest.raises(UserError, match=r"participant\.data_dir .*none is not a folder.*REACH_DRAKE_DATA_DIR"):
        make_participant(config)
    (tmp_path / "ROM_SubjectX_healthyR_Active.mat").write_bytes(b"")
    config = dataclasses.replace(config, data_dir=str(tmp_path), envelope="ROM_Nobody")
    with pytest.raises(UserError, match=r"no ROM_Nobody\.mat in .*there: ROM_SubjectX_healthyR_Active"):
        make_participant(config)


@pytest.mark.skipif(not REAL_DATA.is_dir(), reason="learning-rom data not present")
def test_real_participant_from_another_folder(tmp_path, monkeypatch):
    from reach_drake.envelopes import DATA_DIR_ENV

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(DATA_DIR_ENV, str(REAL_DATA))
    config = parse_participant("real:ROM_Subject0_impairedR_Active", load_scenario(filename=DEFAULT_SCENARIO_FILE).participant)
    profile, about = make_participant(config)
    assert about["file"] == str(REAL_DATA / "ROM_Subject0_impairedR_Active.mat")


def test_references_join_the_bank_without_the_participants_own_subject(tiny_model):
    scenario = load_scenario(data=(
        "session: {num_queries: 2}\npool: {grid_n: 5}\n"
        "references: {enabled: true, per_reference: 3}\n"
        f"participant: {{source: real, envelope: ROM_Subject0_impairedR_Active, data_dir: '{REAL_DATA}'}}"))
    built = build_diagram(scenario, model=tiny_model)
    bank = built.model
    # Subject1's two arms, each read by name and through the toolbox's convention
    assert bank.num_latent == 30 and bank.num_embeddings == 30 + 2 * 2 * 3
    assert {n.split("_")[1] for n in bank.names} == {"Subject1"}
    assert built.pool.n_fields == 42
    # the pool's values are the bank's members, the references' too
    from reach_drake.field import evaluate

    q = built.pool.configs[:7]
    np.testing.assert_allclose(built.pool.F[33, :7], evaluate(bank.decode()[33], q), atol=1e-5)
    np.testing.assert_allclose(bank.field_values(q)[33], evaluate(bank.decode()[33], q), atol=1e-5)
    with pytest.raises(ValueError, match="references.per_reference"):
        load_scenario(data="references: {per_reference: 0}").validate()
    everyone = dataclasses.replace(scenario, references=dataclasses.replace(
        scenario.references, exclude_subjects=["Subject1"]))  # and the participant's Subject0
    with pytest.raises(ValueError, match="every reference is excluded"):
        build_diagram(everyone, model=tiny_model)


@pytest.mark.skipif(not REAL_DATA.is_dir(), reason="learning-rom data not present")
def test_another_labs_subject0_keeps_the_shipped_subject0s_references(tiny_model, tmp_path):
    """A participant is matched to the references by their recordings, not by the name
    SubjectN alone: another lab's folder that reuses "Subject0" for someone else keeps
    all four shipped arms, while a copy of a shared recording under a new name still
    leaves its person out."""
    import scipy.io

    from reach_drake.scenario import participant_own_subjects

    raw = scipy.io.loadmat(REAL_DATA / "ROM_Subject0_impairedR_Active.mat")["ROM_Subject0_impairedR_Active"]
    lab = tmp_path / "lab"
    lab.mkdir()
    scipy.io.savemat(lab / "ROM_Subject0_impairedR_Active.mat", {"x": raw[::2] + 2.0})
    text = "session: {num_queries: 2}\npool: {grid_n: 5}\nreferences: {per_reference: 3}\n"
    built = build_diagram(load_scenario(data=text + (
        f"participant: {{source: real, envelope: ROM_Subject0_impairedR_Active, data_dir: '{lab}'}}")),
        model=tiny_model)
    assert built.model.num_embeddings == 30 + 8 * 3  # four arms in two readings
    # a renamed copy of a shared recording makes the folder the references' dataset, so
    # its Subject0 is then taken for the shared Subject0 as well
    scipy.io.savemat(lab / "ROM_Subject5_impairedR_Active.mat", {"x": raw})
    for envelope, want in (("ROM_Subject0_impairedR_Active", {"Subject0"}), ("ROM_Subject5_impairedR_Active",
                                                                             {"Subject0", "Subject5"})):
        config = dataclasses.replace(Scenario().participant, source="real", data_dir=str(lab), envelope=envelope)
        assert participant_own_subjects(None, make_participant(config)[1]) == want
    config = dataclasses.replace(config, data_dir=str(REAL_DATA), envelope="ROM_Subject1_healthyL_Active")
    assert participant_own_subjects(None, make_participant(config)[1]) == {"Subject1"}


def test_references_level_shift_reaches_the_diagrams_bank(tiny_model):
    """references.level_deg (null: references.DEFAULT_LEVEL_DEG) sets the reference
    copies' whole-boundary level shift in the Diagram's bank; the fits themselves stay."""
    from reach_drake.references import DEFAULT_LEVEL_DEG

    assert DEFAULT_LEVEL_DEG > 0
    text = ("session: {num_queries: 2}\npool: {grid_n: 5}\n"
            f"participant: {{source: real, envelope: ROM_Subject0_impairedR_Active, data_dir: '{REAL_DATA}'}}\n")
    banks = {lv: build_diagram(load_scenario(data=text + f"references: {{per_reference: 4, level_deg: {lv}}}"),
                               model=tiny_model).model for lv in ("null", "0", str(DEFAULT_LEVEL_DEG))}
    lower = {lv: b.decode().lower[30:] for lv, b in banks.items()}
    np.testing.assert_array_equal(lower["null"], lower[str(DEFAULT_LEVEL_DEG)])
    assert not np.array_equal(lower["0"], lower["null"])
    np.testing.assert_array_equal(lower["0"][[0, 4]], lower["null"][[0, 4]])  # each reference's own fit
    with pytest.raises(ValueError, match="references.level_deg must be null or >= 0; got -2"):
        load_scenario(data="references: {level_deg: -2}").validate()


def test_references_acquisition_applies_only_when_the_bank_holds_the_references(tiny_model):
    text = ("session: {num_queries: 2}\npool: {grid_n: 5}\nbelief: {acquisition: entropy, lapse: 0.05}\n"
            "references: {per_reference: 3, acquisition: bald}\n")
    real = load_scenario(data=text + f"participant: {{source: real, envelope: ROM_Subject0_impairedR_Active, "
                                      f"data_dir: '{REAL_DATA}'}}")
    built = build_diagram(real, model=tiny_model)
    assert built.model.num_embeddings == 42  # the references are in the bank ...
    assert built.belief.config.acquisition == built.planner.config.acquisition == "bald"  # ... so BALD
    assert built.belief.config.lapse == 0.05
    assert built.belief.config.lapse_mode == built.planner.config.lapse_mode == "miss"  # belief.lapse_mode_real
    generated = build_diagram(load_scenario(data=text), model=tiny_model)  # latent bank only
    assert generated.model.num_embeddings == 30
    assert generated.belief.config.acquisition == generated.planner.config.acquisition == "entropy"
    assert generated.belief.config.lapse_mode == generated.planner.config.lapse_mode == "coin"  # belief.lapse_mode
    with pytest.raises(ValueError, match="references.acquisition must be null, entropy or bald; got 'random'"):
        load_scenario(data="references: {acquisition: random}").validate()
    with pytest.raises(ValueError, match="belief.lapse_mode_real must be null, coin or miss; got 'guess'"):
        load_scenario(data="belief: {lapse_mode_real: guess}").validate()
    # the rule follows the person, not the bank: a real participant without the references
    # gets the miss lapse, and null keeps belief.lapse_mode
    no_refs = text.replace("references: {", "references: {for_real_participants: false, ")
    real_latent = build_diagram(load_scenario(data=no_refs + f"participant: {{source: real, envelope: "
                                              f"ROM_Subject0_impairedR_Active, data_dir: '{REAL_DATA}'}}"),
                                model=tiny_model)
    assert real_latent.model.num_embeddings == 30 and real_latent.belief.config.lapse_mode == "miss"
    coin = load_scenario(data=text.replace("lapse: 0.05}", "lapse: 0.05, lapse_mode_real: null}") + f"participant: "
                         f"{{source: real, envelope: ROM_Subject0_impairedR_Active, data_dir: '{REAL_DATA}'}}")
    assert build_diagram(coin, model=tiny_model).belief.config.lapse_mode == "coin"
    # the shipped calibration scenario: BALD for real participants, the paper's entropy otherwise
    default = load_scenario(filename=DEFAULT_SCENARIO_FILE)
    assert default.belief.acquisition == "entropy" and default.references.acquisition == "bald"
    # the study variants change only their one key
    variants = Path(__file__).resolve().parents[1] / "studies" / "scenarios"
    entropy = load_scenario(filename=variants / "calibration_entropy.yaml")
    assert entropy.references == dataclasses.replace(default.references, acquisition=None)
    assert entropy.belief == default.belief and entropy.pool == default.pool
    bald = load_scenario(filename=variants / "calibration_bald.yaml")
    assert bald.belief == dataclasses.replace(default.belief, acquisition="bald")
    assert bald.references == default.references and bald.session == default.session


def test_the_lapse_is_a_real_participants_only(tiny_model):
    """The default scenario: no lapse for a generated participant, belief.lapse_real
    (0.05) with belief.lapse_mode_real (miss) for a real one; null keeps belief.lapse;
    the study variants keep what they say."""
    default = load_scenario(filename=DEFAULT_SCENARIO_FILE)
    gen, real = default.belief.to_config(), default.belief.to_config(real=True)
    assert (gen.lapse, real.lapse, real.lapse_mode) == (0.0, 0.05, "miss")
    text = "session: {num_queries: 2}\npool: {grid_n: 5}\nreferences: {for_real_participants: false}\n"
    person = f"participant: {{source: real, envelope: ROM_Subject0_impairedR_Active, data_dir: '{REAL_DATA}'}}\n"
    assert build_diagram(load_scenario(data=text), model=tiny_model).belief.config.lapse == 0.0
    built = build_diagram(load_scenario(data=text + person), model=tiny_model)
    assert built.belief.config.lapse == built.planner.config.lapse == 0.05
    null = load_scenario(data=text + person + "belief: {lapse: 0.02, lapse_real: null}")
    assert build_diagram(null, model=tiny_model).belief.config.lapse == 0.02
    with pytest.raises(ValueError, match="belief.lapse_real must be null or in \\[0, 1\\); got 1.5"):
        load_scenario(data="belief: {lapse_real: 1.5}").validate()
    variants = Path(__file__).resolve().parents[1] / "studies" / "scenarios"
    before = load_scenario(filename=variants / "calibration_lapse_generated.yaml").belief
    assert before == dataclasses.replace(default.belief, lapse=0.05)  # the previous default
    none = load_scenario(filename=variants / "calibration_lapse_0.yaml").belief
    assert none.to_config().lapse == none.to_config(real=True).lapse == 0.0
    coin = load_scenario(filename=variants / "calibration_coin.yaml").belief
    assert [(c.lapse, c.lapse_mode) for c in (coin.to_config(), coin.to_config(real=True))] == [(0.05, "coin")] * 2
    miss = load_scenario(filename=variants / "calibration_miss.yaml").belief.to_config()
    assert (miss.lapse, miss.lapse_mode) == (0.05, "miss")


def test_the_tail_table_is_a_scenario_key(tiny_model):
    """belief.tail_table reaches the Diagram's belief: on by default (the BeliefSystem's
    updates read the pool's table), off computes the tails at every update, with the same
    likelihood."""
    text = "session: {num_queries: 2}\npool: {grid_n: 5}\n"
    on = build_diagram(load_scenario(data=text), model=tiny_model)
    off = build_diagram(load_scenario(data=text + "belief: {tail_table: false}"), model=tiny_model)
    assert on.belief.config.tail_table and not off.belief.config.tail_table
    q = on.pool.configs[3]
    np.testing.assert_array_equal(on.belief._log_likelihood(q, 1.0), off.belief._log_likelihood(q, 1.0))
    assert on.belief._work.tail_at(3) is not None and off.belief._work.tail_at(3) is None


def test_presentable_mask_keeps_targets_near_the_panda_above_the_table():
    p = np.array([[0.5, -0.2, 1.0], [0.5, -0.2, 0.6], [-0.3, -0.2, 1.0]])
    mask = presentable_mask(p, p_WShoulder=[1.10, -0.20, 1.053], max_reach=0.93, min_height=0.02)
    np.testing.assert_array_equal(mask, [True, False, False])


def test_build_diagram_builds_and_simulates(tiny_model):
    scenario = load_scenario(data="session: {num_queries: 2}\npool: {grid_n: 5}")
    built = build_diagram(scenario, model=tiny_model)
    diagram = built.diagram
    names = {diagram.GetSystems()[i].get_name() for i in range(len(diagram.GetSystems()))}
    for name in ("belief", "query_planner", "coordinator", "pose_sensor", "panda_controller"):
        assert name in names
    assert built.meshcat is None and built.reachability_visualizer is None
    assert built.pool.n_fields == 30 and 0 < built.pool.size < 5**4
    assert np.all(np.linalg.norm(built.pool_p_W - [1.10, -0.20, 1.053], axis=1) <= 0.93 + 1e-9)
    # Every input of the study's own systems is wired.
    connected = {(system.get_name(), int(index)) for (system, index) in diagram.connection_map()}
    for system in (built.belief, built.planner, built.coordinator, built.sensor):
        for i in range(system.num_input_ports()):
            assert (system.get_name(), i) in connected, system.get_input_port(i).get_name()
    simulator = make_simulator(built, scenario=scenario)
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    cc = built.coordinator.GetMyContextFromRoot(simulator.get_context())
    assert built.coordinator.phase(cc) in ("present", "attempt")
    q_human = built.plant.GetPositions(built.plant.GetMyContextFromRoot(simulator.get_context()), built.human)
    np.testing.assert_allclose(q_human, built.profile.band.rest, atol=np.deg2rad(5))


def test_the_panda_base_pose_is_a_scenario_key():
    from pydrake.multibody.plant import MultibodyPlant

    from reach_drake.systems.panda import X_W_PANDA_BASE_DEFAULT, add_panda

    assert Scenario().panda.base_pose().IsExactlyEqualTo(X_W_PANDA_BASE_DEFAULT)
    scenario = load_scenario(data="panda: {base_xyz: [0.9, -0.3, 0.72], base_yaw: 3.0}")
    plant = MultibodyPlant(0.0)
    panda = add_panda(plant, X_WBase=scenario.panda.base_pose(), with_target=False)
    plant.Finalize()
    X = plant.GetFrameByName("panda_link0", panda).CalcPoseInWorld(plant.CreateDefaultContext())
    np.testing.assert_allclose(X.translation(), [0.9, -0.3, 0.72])
    np.testing.assert_allclose(X.rotation().ToRollPitchYaw().yaw_angle(), 3.0)
    with pytest.raises(ScenarioError, match="base_xyz"):
        load_scenario(data="panda: {base_xyz: [0.9, -0.3]}")


def test_real_participants_get_the_reference_users_by_default():
    from reach_drake.scenario import refs_in_bank

    generated = load_scenario(filename=DEFAULT_SCENARIO_FILE)
    assert not refs_in_bank(generated)
    real = load_scenario(filename=DEFAULT_SCENARIO_FILE)
    real.participant = parse_participant("real:ROM_Subject0_impairedR_Active", real.participant)
    assert refs_in_bank(real)
    assert refs_in_bank(load_scenario(data="references: {enabled: true}"))
    off = load_scenario(data="references: {for_real_participants: false}")
    off.participant = real.participant
    assert not refs_in_bank(off)


def test_the_default_pool_keeps_only_presentable_targets_with_a_clear_path_from_rest():
    from reach_drake.body import DEFAULT_REST_POSTURE, hand_positions_np, path_clear_of_table
    from reach_drake.scenario import PoolConfig, pool_mask
    from reach_drake.space import SPACE

    q = SPACE.grid(8)
    shoulder = [1.10, -0.20, 1.053]
    present = presentable_mask(hand_positions_np(q), p_WShoulder=shoulder, max_reach=0.93, min_height=0.02)
    keep = pool_mask(q, config=PoolConfig(), p_WShoulder=shoulder)
    assert not (keep & ~present).any()
    np.testing.assert_array_equal(keep, present & path_clear_of_table(q, rest=DEFAULT_REST_POSTURE))
    assert 1000 < keep.sum() < present.sum()  # 1,126 of 1,396 in the default scene
    # a presentable target with the fingertips in the table is dropped
    inside = np.deg2rad([[90.9, 105.0, 77.8, 80.0]])
    assert presentable_mask(hand_positions_np(inside), p_WShoulder=shoulder, max_reach=0.93, min_height=0.02)[0]
    assert not pool_mask(inside, config=PoolConfig(), p_WShoulder=shoulder)[0]
    np.testing.assert_array_equal(pool_mask(q, config=PoolConfig(clear_path=False), p_WShoulder=shoulder), present)


def test_a_miss_lapse_reaches_the_belief_and_the_planner(tiny_model):
    """belief.lapse_mode: miss is the config of the Diagram's belief and planner, and the
    belief system's update uses it (a success far outside a member is not capped)."""
    text = "session: {num_queries: 2}\npool: {grid_n: 5}\nbelief: {lapse: 0.05, lapse_mode: miss}\n"
    built = build_diagram(load_scenario(data=text), model=tiny_model)
    assert built.belief.config.lapse_mode == built.planner.config.lapse_mode == "miss"
    coin = build_diagram(load_scenario(data=text.replace("miss", "coin")), model=tiny_model)
    assert coin.belief.config.lapse_mode == "coin"
    from reach_drake.space import SPACE

    q = SPACE.lower + 0.02 * SPACE.span  # a corner of the joint space: outside most members
    miss_ll, coin_ll = built.belief._log_likelihood(q, 1), coin.belief._log_likelihood(q, 1)
    assert (miss_ll < coin_ll).all() and coin_ll.min() >= np.log(0.025) - 1e-9 > miss_ll.min()
    with pytest.raises(ValueError, match="lapse_mode"):
        load_scenario(data="belief: {lapse_mode: guess}").validate()
