"""The knowledge base: curated ROM propositions in SQLite with FTS5 (BM25) retrieval.

One data file, ``data/propositions.json`` (versioned, ``"version"``), holds the
propositions this package curates: for a condition at a stage (or severity), one joint's
lower or upper active limit as a range of degrees in the package's joint convention
(:data:`reach_drake.space.JOINT_NAMES`; rotation + internal, so an external-rotation
range of 65 deg is a rotation lower bound of -65), with the population it was measured
on, a citation and a status (R read in the source, E estimate). The clinical anchor
table :data:`reach_drake.anchors.all_conditions` stays the home of its own facts: at
build time every anchor condition becomes 8 propositions at stage ``anchor_mild``
(severity 0) and 8 at ``anchor_severe`` (severity 1), citing the anchor's source, so the
two never drift apart.

Tables (SQLite, in memory by default):

* ``propositions`` (id, condition, stage, severity, joint, bound, lo, hi, motion,
  population, citation, status, origin, text)
* ``propositions_fts`` -- FTS5 over text, condition label, synonyms, motion and
  population; ranked with ``bm25()``
* ``conditions`` (name, label, default_stage) and ``stages`` (condition, stage, severity)
* ``synonyms`` (phrase, condition) -- "frozen shoulder" -> adhesive_capsulitis,
  "CVA" -> stroke_hemiparesis, ...
* ``condition_joints`` (condition, joint, role, n) -- ``primary`` joints named by the
  data file, every joint with a proposition counted

Every query is parameterised. User text reaches FTS5 only through :func:`fts_query`,
which keeps alphanumeric words and quotes each as an FTS5 string, so operators (NEAR,
AND, OR, NOT), column filters, ``*``, ``^``, quotes and SQL text are plain words.
"""

from __future__ import annotations

import json
import re
import sqlite3
from dataclasses import dataclass
from pathlib import Path

from ..space import JOINT_NAMES

DATA_FILE = Path(__file__).parent / "data" / "propositions.json"
BOUNDS = ("lower", "upper")
ANCHOR_STAGES = {"anchor_mild": 0.0, "anchor_severe": 1.0}

_SCHEMA = """
CREATE TABLE propositions (
    id TEXT PRIMARY KEY, condition TEXT NOT NULL, stage TEXT NOT NULL, severity REAL NOT NULL,
    joint TEXT NOT NULL, bound TEXT NOT NULL CHECK (bound IN ('lower', 'upper')),
    lo REAL NOT NULL, hi REAL NOT NULL, motion TEXT, population TEXT, citation TEXT NOT NULL,
    status TEXT NOT NULL, origin TEXT NOT NULL, text TEXT NOT NULL);
CREATE TABLE conditions (name TEXT PRIMARY KEY, label TEXT NOT NULL, default_stage TEXT NOT NULL);
CREATE TABLE stages (condition TEXT NOT NULL, stage TEXT NOT NULL, severity REAL NOT NULL,
    PRIMARY KEY (condition, stage));
CREATE TABLE stage_cues (condition TEXT NOT NULL, stage TEXT NOT NULL, phrase TEXT NOT NULL);
CREATE TABLE synonyms (phrase TEXT NOT NULL, condition TEXT NOT NULL, PRIMARY KEY (phrase, condition));
CREATE TABLE condition_joints (condition TEXT NOT NULL, joint TEXT NOT NULL, role TEXT NOT NULL,
    n INTEGER NOT NULL, PRIMARY KEY (condition, joint));
CREATE VIRTUAL TABLE propositions_fts USING fts5(
    id UNINDEXED, text, label, synonyms, motion, population, tokenize = 'porter unicode61');
"""


@dataclass(frozen=True)
class Proposition:
    """One curated fact: ``joint``'s ``bound`` limit lies in [lo, hi] degrees."""

    id: str
    condition: str
    stage: str
    severity: float
    joint: str
    bound: str
    lo: float
    hi: float
    motion: str
    population: str
    citation: str
    status: str
    origin: str
    text: str

    @property
    def value(self) -> float:
        """Point estimate: the middle of the range."""
        return 0.5 * (self.lo + self.hi)


_WORD = re.compile(r"[0-9A-Za-z\u00C0-\uFFFF]+")


def words(text: str) -> list[str]:
    """Lower-case alphanumeric words of ``text`` (every other character separates)."""
    return [w.lower() for w in _WORD.findall(text or "")]


def fts_query(text: str, *, op: str = "OR", max_terms: int = 64) -> str | None:
    """An FTS5 MATCH expression for free text: each word quoted as a string, joined with
    OR (any word may match; BM25 ranks by how many and how rare). Quotes, ``*``, ``^``,
    ``:``, parentheses and keywords such as NEAR or AND lose their meaning. None when the
    text has no words."""
    terms = list(dict.fromkeys(words(text)))[:max_terms]
    if not terms:
        return None
    return f" {op} ".join('"' + t.replace('"', '""') + '"' for t in terms)


def normalise(text: str) -> str:
    """Lower case, words separated by single spaces (for phrase matching)."""
    return " ".join(words(text))


class KnowledgeBase:
    """The knowledge base in an SQLite connection (see module docstring).

    Args:
        data_file: the propositions JSON (default: the shipped one).
        path: SQLite file (default ``":memory:"``); an existing file is rebuilt.
        include_anchors: import :mod:`reach_drake.anchors` as propositions.
    """

    def __init__(self, data_file: str | Path | None = None, *, path: str | Path = ":memory:",
                 include_anchors: bool = True):
        self.data_file = Path(data_file) if data_file is not None else DATA_FILE
        try:
            raw = json.loads(self.data_file.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise FileNotFoundError(f"knowledge file not found: {self.data_file}") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"knowledge file {self.data_file} is not valid JSON: {e}") from None
        self.version = str(raw.get("version", "?"))
        self.severity_words: dict[str, float] = {normalise(k): float(v)
                                                 for k, v in raw.get("severity_words", {}).items()}
        self.cues: list[dict] = list(raw.get("cues", []))
        if str(path) != ":memory:":
            Path(path).unlink(missing_ok=True)
        self.db = sqlite3.connect(str(path))
        self.db.executescript(_SCHEMA)
        self._load(raw, include_anchors)

    # ------------------------------------------------------------------ build
    def _load(self, raw: dict, include_anchors: bool) -> None:
        conds = raw.get("conditions")
        if not isinstance(conds, dict) or not conds:
            raise ValueError(f"{self.data_file}: needs a non-empty 'conditions' object")
        props = list(raw.get("propositions", []))
        if include_anchors:
            props += anchor_propositions()
        cur = self.db.cursor()
        for name, c in conds.items():
            stages = dict(c.get("stages", {}))
            if include_anchors and name in _anchor_names():
                stages.update(ANCHOR_STAGES)
            if not stages:
                raise ValueError(f"{self.data_file}: condition {name!r} has no stages")
            default = c.get("default_stage", next(iter(stages)))
            if default not in stages:
                raise ValueError(f"{self.data_file}: condition {name!r}: default_stage {default!r} "
                                 f"is not one of its stages {sorted(stages)}")
            cur.execute("INSERT INTO conditions VALUES (?, ?, ?)", (name, c.get("label", name), default))
            for st, sev in stages.items():
                cur.execute("INSERT INTO stages VALUES (?, ?, ?)", (name, st, float(sev)))
            for st, phrases in c.get("stage_cues", {}).items():
                if st not in stages:
                    raise ValueError(f"{self.data_file}: condition {name!r}: cue stage {st!r} unknown")
                for ph in phrases:
                    cur.execute("INSERT INTO stage_cues VALUES (?, ?, ?)", (name, st, normalise(ph)))
            for ph in {normalise(s) for s in c.get("synonyms", []) + [name.replace("_", " ")]}:
                cur.execute("INSERT OR IGNORE INTO synonyms VALUES (?, ?)", (ph, name))
            for j in c.get("primary_joints", []):
                if j not in JOINT_NAMES:
                    raise ValueError(f"{self.data_file}: condition {name!r}: unknown joint {j!r}")
                cur.execute("INSERT INTO condition_joints VALUES (?, ?, 'primary', 0)", (name, j))
        sev_of = {(r[0], r[1]): r[2] for r in cur.execute("SELECT condition, stage, severity FROM stages")}
        label_of = dict(cur.execute("SELECT name, label FROM conditions").fetchall())
        syn_of: dict[str, list[str]] = {}
        for ph, cond in cur.execute("SELECT phrase, condition FROM synonyms").fetchall():
            syn_of.setdefault(cond, []).append(ph)
        for p in props:
            pid = p.get("id", "?")
            cond, stage, joint, bound = p.get("condition"), p.get("stage"), p.get("joint"), p.get("bound")
            if cond not in label_of:
                raise ValueError(f"{self.data_file}: proposition {pid!r}: unknown condition {cond!r}")
            if (cond, stage) not in sev_of:
                raise ValueError(f"{self.data_file}: proposition {pid!r}: unknown stage {stage!r} of {cond}")
            if joint not in JOINT_NAMES:
                raise ValueError(f"{self.data_file}: proposition {pid!r}: unknown joint {joint!r}")
            if bound not in BOUNDS:
                raise ValueError(f"{self.data_file}: proposition {pid!r}: bound must be lower or upper")
            lo, hi = (float(v) for v in p["deg"])
            if not lo <= hi:
                raise ValueError(f"{self.data_file}: proposition {pid!r}: deg range {p['deg']} is reversed")
            for key in ("citation", "status", "text"):
                if not p.get(key):
                    raise ValueError(f"{self.data_file}: proposition {pid!r} has no {key}")
            try:
                cur.execute("INSERT INTO propositions VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                            (pid, cond, stage, sev_of[(cond, stage)], joint, bound, lo, hi,
                             p.get("motion", ""), p.get("population", ""), p["citation"], p["status"],
                             p.get("origin", "data"), p["text"]))
            except sqlite3.IntegrityError:
                raise ValueError(f"{self.data_file}: duplicate proposition id {pid!r}") from None
            cur.execute("INSERT INTO propositions_fts VALUES (?, ?, ?, ?, ?, ?)",
                        (pid, p["text"], label_of[cond], " ".join(syn_of.get(cond, [])),
                         p.get("motion", ""), p.get("population", "")))
        for cond, joint, n in cur.execute(
                "SELECT condition, joint, COUNT(*) FROM propositions GROUP BY condition, joint").fetchall():
            self.db.execute("INSERT INTO condition_joints VALUES (?, ?, 'secondary', ?) "
                            "ON CONFLICT (condition, joint) DO UPDATE SET n = excluded.n", (cond, joint, n))
        self.db.commit()

    # ----------------------------------------------------------------- queries
    @property
    def conditions(self) -> list[str]:
        return [r[0] for r in self.db.execute("SELECT name FROM conditions ORDER BY rowid")]

    def label(self, condition: str) -> str:
        row = self.db.execute("SELECT label FROM conditions WHERE name = ?", (condition,)).fetchone()
        if row is None:
            raise KeyError(f"unknown condition {condition!r}")
        return row[0]

    def stages(self, condition: str) -> dict[str, float]:
        """Stage -> severity in [0, 1] (0 the mildest), ordered by severity."""
        return dict(self.db.execute("SELECT stage, severity FROM stages WHERE condition = ? "
                                    "ORDER BY severity", (condition,)).fetchall())

    def default_stage(self, condition: str) -> str:
        row = self.db.execute("SELECT default_stage FROM conditions WHERE name = ?", (condition,)).fetchone()
        if row is None:
            raise KeyError(f"unknown condition {condition!r}")
        return row[0]

    def stage_cues(self, condition: str) -> list[tuple[str, str]]:
        """(phrase, stage) pairs, longest phrase first."""
        return self.db.execute("SELECT phrase, stage FROM stage_cues WHERE condition = ? "
                               "ORDER BY length(phrase) DESC", (condition,)).fetchall()

    def synonyms(self, condition: str | None = None) -> list[tuple[str, str]]:
        """(phrase, condition) pairs (all, or of one condition), longest phrase first."""
        if condition is None:
            return self.db.execute("SELECT phrase, condition FROM synonyms "
                                   "ORDER BY length(phrase) DESC, phrase").fetchall()
        return self.db.execute("SELECT phrase, condition FROM synonyms WHERE condition = ? "
                               "ORDER BY length(phrase) DESC, phrase", (condition,)).fetchall()

    def resolve(self, phrase: str) -> str | None:
        """The condition a phrase names exactly (synonym table), or None."""
        row = self.db.execute("SELECT condition FROM synonyms WHERE phrase = ?", (normalise(phrase),)).fetchone()
        return None if row is None else row[0]

    def joints(self, condition: str, role: str | None = None) -> list[str]:
        """Joints with propositions for ``condition`` (``role="primary"``: the ones the
        data file names as the condition's main limitation)."""
        if role is None:
            rows = self.db.execute("SELECT joint FROM condition_joints WHERE condition = ?", (condition,))
        else:
            rows = self.db.execute("SELECT joint FROM condition_joints WHERE condition = ? AND role = ?",
                                   (condition, role))
        return sorted((r[0] for r in rows), key=JOINT_NAMES.index)

    def propositions(self, condition: str | None = None, *, joint: str | None = None,
                     bound: str | None = None, stage: str | None = None) -> list[Proposition]:
        """Propositions matching every given field (parameterised query)."""
        sql, args = "SELECT * FROM propositions WHERE 1 = 1", []
        for col, val in (("condition", condition), ("joint", joint), ("bound", bound), ("stage", stage)):
            if val is not None:
                sql += f" AND {col} = ?"
                args.append(val)
        return [Proposition(*r) for r in self.db.execute(sql + " ORDER BY severity, id", args)]

    def get(self, pid: str) -> Proposition:
        row = self.db.execute("SELECT * FROM propositions WHERE id = ?", (pid,)).fetchone()
        if row is None:
            raise KeyError(f"unknown proposition {pid!r}")
        return Proposition(*row)

    def search(self, text: str, *, limit: int = 20) -> list[tuple[Proposition, float]]:
        """BM25 retrieval: propositions ranked by relevance to free ``text`` (best first),
        each with its score (higher is better: minus SQLite's bm25()). Empty text or text
        without words returns []."""
        q = fts_query(text)
        if q is None:
            return []
        rows = self.db.execute(
            "SELECT p.*, -bm25(propositions_fts, 0.0, 1.0, 2.0, 3.0, 0.5, 0.3) AS score "
            "FROM propositions_fts JOIN propositions p ON p.id = propositions_fts.id "
            "WHERE propositions_fts MATCH ? ORDER BY score DESC LIMIT ?", (q, int(limit))).fetchall()
        return [(Proposition(*r[:-1]), float(r[-1])) for r in rows]

    def count(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM propositions").fetchone()[0])

    def close(self) -> None:
        self.db.close()


def _anchor_names() -> set[str]:
    from ..anchors import all_conditions

    return set(all_conditions())


def anchor_propositions() -> list[dict]:
    """The anchor table (:func:`reach_drake.anchors.all_conditions`) as propositions:
    each condition's mild and severe ends, one proposition per joint bound."""
    from ..anchors import ANCHOR_TABLE_VERSION, all_conditions

    out = []
    for c in all_conditions().values():
        for stage, table in (("anchor_mild", c.mild), ("anchor_severe", c.severe)):
            for j, (lo, hi) in enumerate(table):
                for bound, v in (("lower", lo), ("upper", hi)):
                    name = JOINT_NAMES[j]
                    out.append({
                        "id": f"anchors:{c.name}:{stage}:{name}:{bound}", "condition": c.name,
                        "stage": stage, "joint": name, "bound": bound, "deg": [float(v), float(v)],
                        "motion": f"{name.replace('_', ' ')} {bound} limit",
                        "population": f"anchors.py v{ANCHOR_TABLE_VERSION} ({stage.split('_')[1]} end)",
                        "citation": c.source, "status": c.status, "origin": "anchors",
                        "text": f"{c.name.replace('_', ' ')} ({stage.split('_')[1]}): "
                                f"{name.replace('_', ' ')} {bound} limit {v:g} degrees"})
    return out


_DEFAULT: KnowledgeBase | None = None


def load_knowledge_base(data_file: str | Path | None = None) -> KnowledgeBase:
    """The shipped knowledge base (built once per process, in memory), or one from
    ``data_file``."""
    global _DEFAULT
    if data_file is not None:
        return KnowledgeBase(data_file)
    if _DEFAULT is None:
        _DEFAULT = KnowledgeBase()
    return _DEFAULT
