"""Clinical knowledge base and text-to-ROM reasoner (paper Sec. IV-C, VI-B).

* :mod:`.kb` -- the curated propositions (``data/propositions.json`` plus the facts of
  :mod:`reach_drake.anchors`, imported at build time) in an SQLite database with an FTS5
  index (BM25 retrieval), a synonym table and condition-joint relations.
* :mod:`.reasoner` -- description text -> retrieved propositions -> per-joint ROM bounds
  with provenance; an optional OpenAI-compatible LLM backend.

Pure Python (stdlib sqlite3, numpy); no pydrake, no torch.
"""

from .kb import KnowledgeBase, Proposition, load_knowledge_base
from .reasoner import RomEstimate, estimate_rom

__all__ = ["KnowledgeBase", "Proposition", "load_knowledge_base", "RomEstimate", "estimate_rom"]
