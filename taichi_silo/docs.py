"""docs/scenes.md's key table, written from the schema in scene.py (so the docs cannot drift)."""
from __future__ import annotations

from dataclasses import MISSING, fields

from .scene import TABLES, Material, Pair


def _default(f) -> str:
    if f.default is MISSING:
        return "required"
    v = f.default
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, str):
        return f'"{v}"' if v else '""'
    if isinstance(v, float):
        return "from mixing rule" if v == -1.0 else f"{v:.4g}"
    return str(v)


def _range(f) -> str:
    """The physical range of a numeric key (schema.py ``_in``): ``[lo, hi]``, with the value meaning unset."""
    text = getattr(f.metadata.get("check"), "range_text", "")
    unit = f.metadata.get("unit", "")
    if unit and text.endswith(" " + unit):
        text = text[: -len(unit) - 1]
    return text.replace("|", "\\|") or "-"


def scene_keys_markdown() -> str:
    rows = ["| table | key | unit | default | range | meaning |", "|---|---|---|---|---|---|"]
    tables = list(TABLES.items())
    tables.insert(3, ("materials.NAME", Material))
    tables.insert(4, ("pairs.grain_grain / grain_wall / grain_base", Pair))
    for name, cls in tables:
        for f in fields(cls):
            md = f.metadata
            doc = md.get("doc", "")
            if md.get("choices"):
                doc += f" (one of: {', '.join(md['choices'])})"
            doc = doc.replace("|", "\\|")            # a literal | (as in |M_r|) would end the table cell
            rows.append(f"| [{name}] | {f.name} | {md.get('unit', '') or '-'} | {_default(f)} | {_range(f)} | {doc} |")
    return "\n".join(rows)
