"""docs/model.md's table "Parameters and their ranges" is ``jaxfdi.sim.params.param_table()``."""

from __future__ import annotations

from pathlib import Path

from jaxfdi.sim.params import param_rules, param_table

ROOT = Path(__file__).resolve().parents[2]


def docs_table() -> str:
    text = (ROOT / "docs" / "model.md").read_text()
    section = text.split("\n## Parameters and their ranges\n", 1)[1].split("\n## ", 1)[0]
    return "\n".join(line for line in section.splitlines() if line.startswith("|"))


def test_the_docs_table_is_the_metadata():
    assert docs_table() == param_table(), "docs/model.md 'Parameters and their ranges' is stale: paste jaxfdi.sim.params.param_table()"
    for name, rule in param_rules().items():
        assert f"| `{name}` |" in docs_table() and rule.allowed in docs_table()
