"""Knowledge base (SQLite + FTS5) and the text -> ROM reasoner."""

import json
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pytest

from reach_drake.anchors import all_conditions
from reach_drake.knowledge import KnowledgeBase, estimate_rom, load_knowledge_base
from reach_drake.knowledge.kb import DATA_FILE, fts_query
from reach_drake.knowledge.reasoner import LLMBackend, population_prior
from reach_drake.space import BOUNDS_DEG, JOINT_NAMES

REQUIRED = ["normal", "adhesive_capsulitis", "stroke_hemiparesis", "cervical_sci", "rotator_cuff_tear",
            "subacromial_impingement", "elbow_flexion_contracture", "brachial_plexus_erb",
            "parkinsons_rigidity", "duchenne_md", "rheumatoid_arthritis", "proximal_humerus_fracture"]


@pytest.fixture(scope="module")
def kb():
    return load_knowledge_base()


def test_kb_builds_from_the_data_file_and_imports_the_anchor_table(kb):
    raw = json.loads(DATA_FILE.read_text())
    assert kb.version == raw["version"]
    assert set(REQUIRED) <= set(kb.conditions)
    anchors = all_conditions()
    assert kb.count() == len(raw["propositions"]) + 16 * len(anchors)
    for name, c in anchors.items():  # one home: the values come from anchors.py
        p = kb.get(f"anchors:{name}:anchor_severe:shoulder_flexion:upper")
        assert p.lo == p.hi == c.severe[1][1] and p.citation == c.source
    for name in REQUIRED:
        props = kb.propositions(name)
        assert props and all(p.citation and p.status for p in props)
        assert {"lower", "upper"} & {p.bound for p in props}
    # facts stay as published (Boone & Azen's 62 deg extension lies beyond Q's 60) and
    # estimates are clipped into the joint space
    assert kb.get("normal:young:boone:ext").lo == -62
    est = estimate_rom("healthy 25 year old", kb)
    assert np.all(est.lower_deg >= BOUNDS_DEG[:, 0]) and np.all(est.upper_deg <= BOUNDS_DEG[:, 1])


def test_bad_data_files_name_the_file_and_the_problem(tmp_path):
    raw = json.loads(DATA_FILE.read_text())
    raw["propositions"][0]["joint"] = "wrist_flexion"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=r"bad\.json.*wrist_flexion"):
        KnowledgeBase(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        KnowledgeBase(bad)
    with pytest.raises(FileNotFoundError, match="missing.json"):
        KnowledgeBase(tmp_path / "missing.json")


def test_bm25_ranks_the_relevant_propositions_first(kb):
    top = [p for p, _ in kb.search("frozen shoulder external rotation", limit=3)]
    assert all(p.condition == "adhesive_capsulitis" and p.joint == "shoulder_rotation" for p in top)
    assert kb.search("Mallet class abduction")[0][0].condition == "brachial_plexus_erb"
    assert kb.search("pseudoparalysis forward flexion")[0][0].id == "rc:massive:collin"
    scores = [s for _, s in kb.search("elbow contracture extension", limit=10)]
    assert scores == sorted(scores, reverse=True)


@pytest.mark.parametrize("text", [
    '"; DROP TABLE propositions; --', "frozen NEAR(shoulder rotation, 2)", "text:stroke", "abduct*",
    "^stroke", 'stroke" OR "x', "(((", "AND OR NOT", "synonyms : stroke - elbow", "'", "",
    "robert'); DELETE FROM synonyms; --"])
def test_fts_syntax_and_sql_in_user_text_are_plain_words(kb, text):
    n, n_syn = kb.count(), len(kb.synonyms())
    hits = kb.search(text)  # never raises
    assert kb.count() == n and len(kb.synonyms()) == n_syn
    assert kb.resolve(text) in (None, *kb.conditions)  # punctuation is ignored, never executed
    q = fts_query(text)
    if q is not None:
        assert all(t.startswith('"') and t.endswith('"') for t in q.split(" OR "))
    if text == "text:stroke":  # a column filter would have matched stroke texts only
        assert {p.condition for p, _ in hits} >= {"stroke_hemiparesis"}
    est = estimate_rom(text, kb)
    assert est.lower_deg.shape == (4,) and np.all(est.lower_deg < est.upper_deg)


def test_synonyms_and_condition_joint_relations(kb):
    assert kb.resolve("Frozen Shoulder") == "adhesive_capsulitis"
    assert kb.resolve("CVA") == kb.resolve("stroke") == "stroke_hemiparesis"
    assert kb.resolve("Erb's palsy") == "brachial_plexus_erb"
    assert kb.joints("elbow_flexion_contracture", role="primary") == ["elbow_flexion"]
    assert "shoulder_rotation" in kb.joints("adhesive_capsulitis")
    for text, cond in [("I had a CVA in May", "stroke_hemiparesis"), ("my frozen shoulder", "adhesive_capsulitis"),
                       ("quadriplegic since 2010", "cervical_sci"), ("I have RA", "rheumatoid_arthritis")]:
        assert [c["condition"] for c in estimate_rom(text, kb).conditions] == [cond], text


def test_reasoner_reports_provenance_of_every_bound(kb):
    est = estimate_rom("Severe frozen shoulder on the left; I cannot lift my arm above shoulder height.", kb)
    (c,) = est.conditions
    assert c["condition"] == "adhesive_capsulitis" and c["severity"] == 1.0
    assert est.side == "left" and est.matched and not est.warnings
    assert est.cues == ["cue:below_shoulder"]
    assert est.upper_deg[1] <= 90 and est.upper_deg[0] <= 90
    for joint in JOINT_NAMES:
        for bound in ("lower", "upper"):
            entry = est.provenance[joint][bound]
            assert entry["rule"] and entry["propositions"]
            for pid in entry["propositions"]:
                if not pid.startswith("cue:"):
                    assert kb.get(pid).condition == "adhesive_capsulitis"
    er = est.provenance["shoulder_rotation"]["lower"]
    assert "ac:frozen:er" in er["propositions"] and er["value"] == est.lower_deg[2]
    assert "cue:below_shoulder" in est.provenance["shoulder_flexion"]["upper"]["propositions"]
    json.dumps(est.to_dict())


def test_severity_words_order_the_bounds_and_negation_drops_a_condition(kb):
    flex = [estimate_rom(f"{s} stroke", kb).upper_deg[1] for s in ("mild", "moderate", "severe")]
    assert flex[0] > flex[1] > flex[2]
    c5, c7 = estimate_rom("C5 spinal cord injury", kb), estimate_rom("C7 spinal cord injury", kb)
    assert c5.upper_deg[0] < c7.upper_deg[0] and c5.conditions[0]["stage"] == "c5"
    est = estimate_rom("no stroke, just a frozen shoulder", kb)
    assert [c["condition"] for c in est.conditions] == ["adhesive_capsulitis"]
    assert estimate_rom("I can lift my arm above shoulder height", kb).cues == []


def test_two_conditions_combine_to_the_most_restrictive_bounds(kb):
    a = estimate_rom("rheumatoid arthritis", kb)
    b = estimate_rom("frozen shoulder", kb)
    both = estimate_rom("rheumatoid arthritis and a frozen shoulder", kb)
    np.testing.assert_allclose(both.lower_deg, np.maximum(a.lower_deg, b.lower_deg))
    np.testing.assert_allclose(both.upper_deg, np.minimum(a.upper_deg, b.upper_deg))
    assert "most restrictive" in json.dumps(both.provenance)


@pytest.mark.parametrize("text", ["", "   ", None, "I like pizza", "?!", "my arm"])
def test_empty_or_unmatched_text_gives_the_population_prior_with_a_warning(kb, text):
    est = estimate_rom(text, kb)
    assert not est.matched and est.warnings and not est.conditions
    pop = population_prior(kb)
    np.testing.assert_allclose(est.lower_deg, pop.lower_deg)
    np.testing.assert_allclose(est.upper_deg, pop.upper_deg)


# ------------------------------------------------------------- LLM backend (local fake)
class _FakeLLM(BaseHTTPRequestHandler):
    reply: dict = {}
    status = 200
    seen: list = []

    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        type(self).seen.append((self.path, self.headers.get("Authorization"), body))
        data = json.dumps({"choices": [{"message": {"content": json.dumps(type(self).reply)}}]}).encode()
        self.send_response(type(self).status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *a):
        pass


@pytest.fixture
def fake_llm():
    server = HTTPServer(("127.0.0.1", 0), _FakeLLM)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    _FakeLLM.seen, _FakeLLM.status = [], 200
    yield f"http://127.0.0.1:{server.server_port}/v1"
    server.shutdown()
    server.server_close()


def test_llm_backend_refines_the_rules_through_an_openai_compatible_endpoint(kb, fake_llm):
    _FakeLLM.reply = {"bounds": {"shoulder_flexion": [-20, 75], "elbow_flexion": [15, 120]},
                      "reasoning": "frozen stage"}
    backend = LLMBackend.from_env({"REACH_DRAKE_LLM_URL": fake_llm, "REACH_DRAKE_LLM_MODEL": "fake",
                                   "REACH_DRAKE_LLM_API_KEY": "k"})
    rules = estimate_rom("frozen shoulder", kb)
    est = estimate_rom("frozen shoulder", kb, backend=backend)
    path, auth, body = _FakeLLM.seen[0]
    assert path == "/v1/chat/completions" and auth == "Bearer k" and body["model"] == "fake"
    assert "frozen shoulder" in body["messages"][1]["content"] and "ac:frozen:er" in body["messages"][1]["content"]
    assert est.backend == "llm"
    assert list(est.bounds_deg[1]) == [-20, 75] and list(est.bounds_deg[3]) == [15, 120]
    np.testing.assert_allclose(est.bounds_deg[0], rules.bounds_deg[0])  # joints it left out keep the rules
    assert "llm fake" in est.provenance["shoulder_flexion"]["upper"]["rule"]
    assert est.provenance["llm_reasoning"] == "frozen stage"


def test_a_failing_llm_keeps_the_rule_estimate_with_a_warning(kb, fake_llm):
    _FakeLLM.status = 500
    rules = estimate_rom("frozen shoulder", kb)
    est = estimate_rom("frozen shoulder", kb, backend=LLMBackend(fake_llm, "fake", timeout=5))
    assert est.backend == "rules" and any("LLM backend failed" in w for w in est.warnings)
    np.testing.assert_allclose(est.bounds_deg, rules.bounds_deg)
    _FakeLLM.status, _FakeLLM.reply = 200, {"bounds": {"elbow_flexion": [90, 10]}}
    est = estimate_rom("frozen shoulder", kb, backend=LLMBackend(fake_llm, "fake", timeout=5))
    assert est.backend == "rules" and "bad bounds" in est.warnings[-1]
    assert LLMBackend.from_env({}) is None
    with pytest.raises(ValueError, match="ftp://x"):
        LLMBackend("ftp://x", "m")
