"""Description text -> per-joint ROM bounds with provenance (the paper's LLM step, Sec. VI-B).

The rule path (default, offline, deterministic):

1. **Conditions.** Synonym phrases of the knowledge base found in the text as whole
   words ("frozen shoulder", "CVA", "C6 tetraplegia", ...; longest first, no overlaps,
   skipped when negated: "no stroke", "never had a stroke"). When no synonym matches,
   BM25 retrieval over the propositions (:meth:`KnowledgeBase.search`) with generic words
   ("arm", "shoulder", "degrees", ...) removed; the condition with the largest summed
   score over the top hits is taken if that sum clears :data:`BM25_MIN_SCORE`. "normal"
   is dropped when another condition is also named.
2. **Stage / severity.** Per condition: a stage cue of the data file ("frozen stage",
   "C5", "Mallet 3", "six weeks", "elderly"), else a severity word ("mild" 0, "moderate"
   0.5, "severe" 1, ...), else an age ("72 years old", for ``normal``), else the
   condition's default stage. The result is a severity s in [0, 1].
3. **Bounds.** Per joint and bound, the condition's propositions are grouped by their
   stage's severity (the middle of each proposition's range, averaged within a level)
   and linearly interpolated at s (clamped at the ends). A joint bound without any
   proposition for the condition takes the normal adult value (``normal`` at its
   default stage) and says so.
4. **Several conditions** combine per joint as the most restrictive (largest lower,
   smallest upper bound), as :func:`reach_drake.population._mixture` does.
5. **Functional cues** of the data file ("cannot lift above shoulder" -> abduction and
   flexion upper <= 90, "can't straighten my elbow" -> elbow lower >= 30, ...) clip the
   bounds when the phrase is negated in its clause.
6. **Side** ("left", "right", "both") is reported; bounds are for the affected arm in
   the package's right-arm convention (left arms map without sign changes, see
   :data:`reach_drake.envelopes.LEFT_ARM_MIRROR`).

Empty or unmatched text gives the *population prior* -- the mean over every condition
at its default stage, with a wide uncertainty -- and a warning, never an exception.

The optional LLM backend (:class:`LLMBackend`; off unless configured) sends the text,
the retrieved propositions and the rule estimate to an OpenAI-compatible
``/chat/completions`` endpoint (stdlib ``urllib``) and takes its JSON bounds when they
are valid, else keeps the rule estimate with a warning.

Pure Python + numpy; no pydrake, no torch.
"""

from __future__ import annotations

import json
import math
import os
import re
import urllib.error
import urllib.request
from dataclasses import dataclass, field

import numpy as np

from ..space import BOUNDS_DEG, JOINT_NAMES
from .kb import KnowledgeBase, Proposition, load_knowledge_base, normalise, words

BM25_MIN_SCORE = 4.0
"""Minimum summed BM25 score of a condition's top propositions for a retrieval-only match
(chosen once on the KB's own proposition texts, not on the held-out descriptions)."""

SIGMA_MIN_DEG = 7.5
"""Smallest uncertainty (standard deviation, degrees) of a predicted bound; a bound's
sigma is the larger of this and the half-width of its propositions' ranges."""

POPULATION_SIGMA_DEG = 30.0
"""Uncertainty of the population prior's bounds (no condition recognised)."""

MIN_SPAN_DEG = 10.0

GENERIC_WORDS = frozenset("""
a an the i my me we our you your he she his her they their it its is am are was were be been
have has had having do does did of in on at to for from with by and or but not no so very
arm arms shoulder shoulders elbow elbows hand hands degree degrees motion range movement move
moving limited limit limits limitation side left right both can cannot cant t don dont get got
up down out than then that this these those what which who when where how also just about
bit little lot much more most less some any all one two three year years ago old since because
feel feels felt hurt hurts pain painful stiff weak weakness problem problems trouble difficulty
""".split())

NEGATIONS = ("can't", "cant", "cannot", "can not", "unable to", "not able to", "no longer", "couldn't",
             "could not", "don't", "do not", "won't", "will not", "impossible to", "struggle to",
             "struggling to", "never")
_NEG_WORDS = tuple(normalise(n) for n in NEGATIONS)
_CONDITION_NEGATIONS = ("no", "not", "never", "without", "ruled out", "no history of", "denies")


@dataclass
class RomEstimate:
    """Predicted ROM bounds (degrees, :data:`JOINT_NAMES` order) and where they came from.

    Attributes:
        lower_deg, upper_deg: (4,) bounds.
        sigma_deg: (8,) uncertainty of each bound (lower bounds, then upper bounds).
        conditions: recognised conditions, each {"condition", "stage", "severity",
            "matched_by"}.
        side: "left", "right", "both" or None.
        provenance: per joint, per bound: {"value", "propositions": [ids], "rule"}.
        cues: functional cues applied (ids).
        warnings: e.g. "no condition recognised ...".
        matched: False when the population prior was returned.
        backend: "rules" or "llm".
    """

    lower_deg: np.ndarray
    upper_deg: np.ndarray
    sigma_deg: np.ndarray
    conditions: list[dict] = field(default_factory=list)
    side: str | None = None
    provenance: dict = field(default_factory=dict)
    cues: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    matched: bool = True
    backend: str = "rules"
    text: str = ""

    @property
    def bounds_deg(self) -> np.ndarray:
        """(4, 2) bounds, columns (lower, upper)."""
        return np.stack([self.lower_deg, self.upper_deg], axis=1)

    @property
    def vector(self) -> np.ndarray:
        """(8,) lower bounds then upper bounds (the layout of anchors.anchor_vectors)."""
        return np.concatenate([self.lower_deg, self.upper_deg])

    def to_dict(self) -> dict:
        return {"text": self.text, "matched": self.matched, "backend": self.backend, "side": self.side,
                "conditions": self.conditions, "cues": self.cues, "warnings": self.warnings,
                "bounds_deg": {j: [float(self.lower_deg[i]), float(self.upper_deg[i])]
                               for i, j in enumerate(JOINT_NAMES)},
                "sigma_deg": {j: [float(self.sigma_deg[i]), float(self.sigma_deg[4 + i])]
                              for i, j in enumerate(JOINT_NAMES)},
                "provenance": self.provenance}


# ------------------------------------------------------------------ matching helpers
def _find(phrase_words: list[str], tw: list[str]) -> list[int]:
    """Start indices of the word sequence ``phrase_words`` in ``tw``."""
    n = len(phrase_words)
    if n == 0:
        return []
    return [i for i in range(len(tw) - n + 1) if tw[i:i + n] == phrase_words]


def _preceded_by(tw: list[str], start: int, negs, window: int) -> bool:
    """Whether one of ``negs`` (normalised phrases) ends within ``window`` words before
    ``start``, inside the same clause (the caller splits clauses)."""
    lo = max(0, start - window)
    before = tw[lo:start]
    for n in negs:
        nw = n.split()
        for i in range(len(before) - len(nw) + 1):
            if before[i:i + len(nw)] == nw:
                return True
    return False


def _clauses(text: str) -> list[list[str]]:
    """Word lists of the text's clauses (split at . , ; : ! ? and 'but')."""
    parts = re.split(r"[.,;:!?()\n]+|\bbut\b|\bhowever\b", text.lower())
    return [words(p.replace("'", "")) for p in parts if words(p)]


def _words_keep_apostrophes(text: str) -> list[str]:
    return words(text.lower().replace("'", ""))


def _side(tw: list[str]) -> str | None:
    s = set(tw)
    if {"both", "bilateral", "bilaterally"} & s:
        return "both"
    left, right = "left" in s, "right" in s
    if left and not right:
        return "left"
    if right and not left:
        return "right"
    return None


_AGE = re.compile(r"\b(?:aged?\s+|i\s*am\s+|i'm\s+)?(\d{2})\s*(?:years?\s*old|y/?o|yrs?\b|-year-old)", re.I)
_AGE2 = re.compile(r"\b(?:aged|age)\s+(\d{2})\b", re.I)


def _age(text: str) -> int | None:
    m = _AGE.search(text) or _AGE2.search(text)
    return int(m.group(1)) if m else None


def _normal_stage_for_age(age: int) -> str:
    return "young_adult" if age < 45 else ("middle_aged" if age < 65 else "older_adult")


# ----------------------------------------------------------------------- the rules
def _interpolate(kb: KnowledgeBase, condition: str, joint: str, bound: str, s: float):
    """(value, half-width, proposition ids, rule) of one bound at severity s, or None."""
    props = kb.propositions(condition, joint=joint, bound=bound)
    if not props:
        return None
    levels: dict[float, list[Proposition]] = {}
    for p in props:
        levels.setdefault(round(p.severity, 6), []).append(p)
    sev = np.array(sorted(levels))
    val = np.array([np.mean([p.value for p in levels[k]]) for k in sev])
    half = np.array([np.mean([(p.hi - p.lo) / 2 for p in levels[k]]) for k in sev])
    if s <= sev[0] or len(sev) == 1:
        k = [sev[0]] if s <= sev[0] else [sev[-1]]
        rule = f"severity {s:.2f}: level {k[0]:.2f} (nearest end)" if s != k[0] else f"level {k[0]:.2f}"
        idx = 0 if s <= sev[0] else len(sev) - 1
        return float(val[idx]), float(half[idx]), [p.id for p in levels[k[0]]], rule
    if s >= sev[-1]:
        return float(val[-1]), float(half[-1]), [p.id for p in levels[sev[-1]]], \
            f"severity {s:.2f}: level {sev[-1]:.2f}" + (" (nearest end)" if s > sev[-1] else "")
    i = int(np.searchsorted(sev, s, side="right")) - 1
    if math.isclose(sev[i], s):
        return float(val[i]), float(half[i]), [p.id for p in levels[sev[i]]], f"level {sev[i]:.2f}"
    t = (s - sev[i]) / (sev[i + 1] - sev[i])
    v = (1 - t) * val[i] + t * val[i + 1]
    h = (1 - t) * half[i] + t * half[i + 1]
    ids = [p.id for p in levels[sev[i]]] + [p.id for p in levels[sev[i + 1]]]
    return float(v), float(h), ids, f"interpolated at severity {s:.2f} between levels {sev[i]:.2f} and {sev[i + 1]:.2f}"


def condition_bounds(kb: KnowledgeBase, condition: str, severity: float):
    """(lower (4,), upper (4,), half-widths (8,), provenance) of one condition at a severity."""
    lower, upper, half = np.empty(4), np.empty(4), np.empty(8)
    prov = {}
    normal_s = kb.stages("normal")[kb.default_stage("normal")] if "normal" in kb.conditions else None
    for j, joint in enumerate(JOINT_NAMES):
        prov[joint] = {}
        for b, bound in enumerate(("lower", "upper")):
            got = _interpolate(kb, condition, joint, bound, severity)
            if got is None and normal_s is not None:
                got = _interpolate(kb, "normal", joint, bound, normal_s)
                if got is not None:
                    got = (got[0], got[1], got[2], f"no {condition} proposition: normal adult value")
            if got is None:
                v = float(BOUNDS_DEG[j, b])
                got = (v, 0.0, [], "no proposition: joint-space bound")
            v, h, ids, rule = got
            (lower if b == 0 else upper)[j] = v
            half[b * 4 + j] = h
            prov[joint][bound] = {"value": v, "propositions": ids, "rule": f"{condition}: {rule}"}
    return lower, upper, half, prov


def _match_conditions(kb: KnowledgeBase, text: str) -> list[dict]:
    """Conditions named in the text (see module docstring, step 1)."""
    tw = _words_keep_apostrophes(text)
    taken = np.zeros(len(tw), dtype=bool)
    found: dict[str, dict] = {}
    for phrase, cond in kb.synonyms():
        pw = phrase.split()
        for start in _find(pw, tw):
            if taken[start:start + len(pw)].any():
                continue
            taken[start:start + len(pw)] = True
            if _preceded_by(tw, start, _CONDITION_NEGATIONS, 3) and cond != "normal":
                continue
            found.setdefault(cond, {"condition": cond, "matched_by": f"synonym {phrase!r}", "at": start})
    if not found:
        content = " ".join(w for w in words(text) if w not in GENERIC_WORDS)
        if content:
            scores: dict[str, float] = {}
            for p, sc in kb.search(content, limit=20):
                scores[p.condition] = scores.get(p.condition, 0.0) + sc
            if scores:
                best = max(scores, key=scores.get)
                if scores[best] >= BM25_MIN_SCORE:
                    found[best] = {"condition": best, "at": 0,
                                   "matched_by": f"bm25 retrieval (score {scores[best]:.1f} over the top hits)"}
    if len(found) > 1:
        found.pop("normal", None)
    return sorted(found.values(), key=lambda d: d["at"])


def _stage_of(kb: KnowledgeBase, condition: str, text: str) -> tuple[str | None, float, str]:
    tw = _words_keep_apostrophes(text)
    stages = kb.stages(condition)
    for phrase, stage in kb.stage_cues(condition):
        if _find(phrase.split(), tw):
            return stage, stages[stage], f"stage cue {phrase!r}"
    for phrase in sorted(kb.severity_words, key=len, reverse=True):
        if _find(phrase.split(), tw):
            s = kb.severity_words[phrase]
            near = min(stages, key=lambda k: abs(stages[k] - s))
            return (near if math.isclose(stages[near], s) else None), s, f"severity word {phrase!r}"
    if condition == "normal":
        age = _age(text)
        if age is not None:
            st = _normal_stage_for_age(age)
            return st, stages[st], f"age {age}"
    st = kb.default_stage(condition)
    return st, stages[st], "default stage (no stage or severity in the text)"


def _apply_cues(kb: KnowledgeBase, text: str, lower, upper, prov) -> list[str]:
    applied = []
    clauses = _clauses(text)
    for cue in kb.cues:
        hit = None
        for cw in clauses:
            for ph in cue["phrases"]:
                for start in _find(normalise(ph.replace("'", "")).split(), cw):
                    if not cue.get("negated", True) or _preceded_by(cw, start, _NEG_WORDS, 6):
                        hit = ph
                        break
                if hit:
                    break
            if hit:
                break
        if not hit:
            continue
        applied.append(cue["id"])
        for c in cue["constraints"]:
            j = JOINT_NAMES.index(c["joint"])
            entry = prov[c["joint"]][c["bound"]]
            if c["bound"] == "upper" and "max" in c and upper[j] > c["max"]:
                upper[j] = float(c["max"])
                entry.update(value=upper[j], rule=entry["rule"] + f"; clipped to <= {c['max']} by "
                             f"{cue['id']} ({hit!r})")
                entry["propositions"] = entry["propositions"] + [cue["id"]]
            if c["bound"] == "lower" and "min" in c and lower[j] < c["min"]:
                lower[j] = float(c["min"])
                entry.update(value=lower[j], rule=entry["rule"] + f"; raised to >= {c['min']} by "
                             f"{cue['id']} ({hit!r})")
                entry["propositions"] = entry["propositions"] + [cue["id"]]
    return applied


def population_prior(kb: KnowledgeBase) -> RomEstimate:
    """The mean over every condition at its default stage, sigma POPULATION_SIGMA_DEG."""
    lows, ups = [], []
    for c in kb.conditions:
        lo, up, _, _ = condition_bounds(kb, c, kb.stages(c)[kb.default_stage(c)])
        lows.append(lo)
        ups.append(up)
    lower, upper = np.mean(lows, axis=0), np.mean(ups, axis=0)
    prov = {j: {b: {"value": float((lower if b == "lower" else upper)[i]), "propositions": [],
                    "rule": "population prior: mean over every condition at its default stage"}
                for b in ("lower", "upper")} for i, j in enumerate(JOINT_NAMES)}
    return RomEstimate(lower, upper, np.full(8, POPULATION_SIGMA_DEG), provenance=prov, matched=False)


def _finish(lower, upper, prov):
    lo_q, hi_q = BOUNDS_DEG[:, 0], BOUNDS_DEG[:, 1]
    lower = np.clip(lower, lo_q, hi_q - MIN_SPAN_DEG)
    upper = np.clip(upper, lower + MIN_SPAN_DEG, hi_q)
    for i, j in enumerate(JOINT_NAMES):
        prov[j]["lower"]["value"] = float(lower[i])
        prov[j]["upper"]["value"] = float(upper[i])
    return lower, upper


def estimate_rom(text: str | None, kb: KnowledgeBase | None = None, *,
                 backend: "LLMBackend | None" = None) -> RomEstimate:
    """ROM bounds for a plain-language description (module docstring). Never raises on
    the text: empty or unmatched text gives the population prior with a warning."""
    kb = kb or load_knowledge_base()
    text = "" if text is None else str(text)
    if not words(text):
        est = population_prior(kb)
        est.warnings.append("empty description: using the population prior")
        est.text = text
        return est
    found = _match_conditions(kb, text)
    side = _side(words(text))
    if not found:
        est = population_prior(kb)
        est.text, est.side = text, side
        est.warnings.append("no condition recognised in the description: using the population prior")
        cue_low, cue_up = est.lower_deg.copy(), est.upper_deg.copy()
        est.cues = _apply_cues(kb, text, cue_low, cue_up, est.provenance)
        if est.cues:  # functional cues still inform the prior
            est.lower_deg, est.upper_deg = _finish(cue_low, cue_up, est.provenance)
        return _maybe_llm(est, kb, backend)
    lower = np.full(4, -np.inf)
    upper = np.full(4, np.inf)
    half = np.zeros(8)
    prov: dict = {}
    conds = []
    for f in found:
        stage, s, how = _stage_of(kb, f["condition"], text)
        lo, up, h, p = condition_bounds(kb, f["condition"], s)
        conds.append({"condition": f["condition"], "stage": stage, "severity": s,
                      "matched_by": f["matched_by"], "stage_by": how})
        for j, joint in enumerate(JOINT_NAMES):
            for b, (mine, new, cmp) in enumerate(((lower, lo, np.greater), (upper, up, np.less))):
                bound = ("lower", "upper")[b]
                if joint not in prov or cmp(new[j], mine[j]):
                    if joint in prov and bound in prov[joint] and len(found) > 1:
                        p[joint][bound]["rule"] += " (most restrictive of the named conditions)"
                    prov.setdefault(joint, {})[bound] = p[joint][bound]
                    mine[j] = new[j]
                    half[b * 4 + j] = h[b * 4 + j]
    # a pair of conditions that disagree completely keeps the first condition's interval
    bad = lower >= upper - MIN_SPAN_DEG
    if bad.any():
        lo0, up0, _, p0 = condition_bounds(kb, conds[0]["condition"], conds[0]["severity"])
        for j in np.flatnonzero(bad):
            lower[j], upper[j] = lo0[j], up0[j]
            prov[JOINT_NAMES[j]] = p0[JOINT_NAMES[j]]
    cues = _apply_cues(kb, text, lower, upper, prov)
    lower, upper = _finish(lower, upper, prov)
    est = RomEstimate(lower, upper, np.maximum(half, SIGMA_MIN_DEG), conditions=conds, side=side,
                      provenance=prov, cues=cues, text=text)
    return _maybe_llm(est, kb, backend)


# --------------------------------------------------------------------- LLM backend
ENV_URL, ENV_MODEL, ENV_KEY = "REACH_DRAKE_LLM_URL", "REACH_DRAKE_LLM_MODEL", "REACH_DRAKE_LLM_API_KEY"

_SYSTEM_PROMPT = (
    "You estimate active upper-limb range of motion from a short description of a person. "
    "Joints, in degrees: shoulder_abduction (+ abduction), shoulder_flexion (+ flexion, - extension), "
    "shoulder_rotation (+ internal, - external rotation), elbow_flexion (0 = straight, + flexion). "
    "Use the clinical propositions given (each with a citation) and the rule-based estimate. "
    'Answer with JSON only: {"bounds": {JOINT: [lower, upper], ...}, "reasoning": "one short paragraph"}.')


class LLMBackend:
    """An OpenAI-compatible chat-completions endpoint that may refine the rule estimate.

    Configure with arguments or the environment: ``REACH_DRAKE_LLM_URL`` (base URL, e.g.
    ``http://127.0.0.1:8000/v1``; ``/chat/completions`` is appended), ``REACH_DRAKE_LLM_MODEL``
    and optionally ``REACH_DRAKE_LLM_API_KEY`` (sent as a Bearer token). Off by default:
    :func:`estimate_rom` uses it only when one is passed in.
    """

    def __init__(self, url: str, model: str, *, api_key: str | None = None, timeout: float = 30.0):
        if not url or not re.match(r"^https?://", url):
            raise ValueError(f"LLM endpoint URL must start with http:// or https://; got {url!r}")
        if not model:
            raise ValueError("LLM backend needs a model name")
        self.url = url.rstrip("/") + "/chat/completions"
        self.model, self.api_key, self.timeout = model, api_key, float(timeout)

    @classmethod
    def from_env(cls, environ=None) -> "LLMBackend | None":
        env = os.environ if environ is None else environ
        url = env.get(ENV_URL)
        if not url:
            return None
        return cls(url, env.get(ENV_MODEL, ""), api_key=env.get(ENV_KEY) or None)

    def request(self, text: str, estimate: RomEstimate, propositions: list[Proposition]) -> dict:
        facts = "\n".join(f"- [{p.id}] {p.text} ({p.joint} {p.bound} {p.lo:g}..{p.hi:g} deg; "
                          f"{p.citation}; {p.status})" for p in propositions)
        user = (f"Description: {text}\n\nRetrieved propositions:\n{facts or '(none)'}\n\n"
                f"Rule-based estimate: {json.dumps(estimate.to_dict()['bounds_deg'])}")
        body = {"model": self.model, "temperature": 0,
                "messages": [{"role": "system", "content": _SYSTEM_PROMPT}, {"role": "user", "content": user}]}
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        req = urllib.request.Request(self.url, data=json.dumps(body).encode(), headers=headers, method="POST")
        with urllib.request.urlopen(req, timeout=self.timeout) as resp:
            reply = json.loads(resp.read().decode("utf-8"))
        content = reply["choices"][0]["message"]["content"]
        m = re.search(r"\{.*\}", content, re.S)
        if m is None:
            raise ValueError("reply holds no JSON object")
        return json.loads(m.group(0))


def _maybe_llm(est: RomEstimate, kb: KnowledgeBase, backend: LLMBackend | None) -> RomEstimate:
    if backend is None:
        return est
    retrieved = [p for p, _ in kb.search(est.text, limit=12)] if words(est.text) else []
    for c in est.conditions:
        retrieved += [p for p in kb.propositions(c["condition"]) if p not in retrieved][:24]
    try:
        answer = backend.request(est.text, est, retrieved)
        b = answer["bounds"]
        lower, upper = est.lower_deg.copy(), est.upper_deg.copy()
        for i, j in enumerate(JOINT_NAMES):
            if j not in b:
                continue
            lo, hi = (float(v) for v in b[j])
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"bad bounds for {j}: {b[j]!r}")
            lower[i], upper[i] = lo, hi
    except (urllib.error.URLError, OSError, ValueError, KeyError, TypeError, IndexError) as e:
        est.warnings.append(f"LLM backend failed ({type(e).__name__}: {e}); kept the rule estimate")
        return est
    ids = [p.id for p in retrieved]
    for i, j in enumerate(JOINT_NAMES):
        for bound, v in (("lower", lower[i]), ("upper", upper[i])):
            rule = est.provenance[j][bound]
            est.provenance[j][bound] = {"value": float(v), "propositions": ids,
                                        "rule": f"llm {backend.model} (rule estimate was {rule['value']:.1f}: "
                                                f"{rule['rule']})"}
    est.lower_deg, est.upper_deg = _finish(lower, upper, est.provenance)
    est.backend = "llm"
    est.matched = True if est.conditions else est.matched
    if isinstance(answer.get("reasoning"), str):
        est.provenance["llm_reasoning"] = answer["reasoning"][:2000]
    return est
