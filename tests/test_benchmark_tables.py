"""The committed benchmark tables are what benchmarks/tables.py generates from the records."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import records  # noqa: E402
import tables  # noqa: E402


def test_committed_tables_equal_generated():
    stale = [str(p.relative_to(ROOT)) for p, text in tables.generated().items()
             if not p.exists() or p.read_text() != text]
    assert not stale, f"out of date with benchmarks/results: {stale}; run `python benchmarks/tables.py`"


def test_every_record_has_the_keys_and_its_id_is_its_path():
    found = sorted(records.RESULTS_DIR.glob("*/*.json"))
    assert len(found) >= 30
    for path in found:
        r = json.loads(path.read_text())
        assert set(records.KEYS) <= set(r), path
        assert r["id"] == f"{path.parent.name}/{path.stem}", path
        assert isinstance(r["value"], (int, float)) and isinstance(r["seeds"], list), path
        assert isinstance(r["extra"], dict) and r["command"], path


def test_write_record_fills_the_machine_fields_and_a_new_group_gets_a_table(tmp_path):
    path = records.write_record("newgroup", "thing", title="A new figure", metric="success (%)",
                                value=91.25, se=0.5, seeds=[0, 1], command="tdrl eval RUN", root=tmp_path)
    r = json.loads(path.read_text())
    assert r["id"] == "newgroup/thing" and r["cpu"] and r["date"].count("-") == 2
    page = tables.benchmarks_page(records.load_records(tmp_path), docs=True)
    assert "### newgroup" in page and "A new figure" in page and "**91.2 ± 0.5 %**" in page


def test_a_changed_record_changes_the_page(tmp_path):
    records.write_record("dqn", "x", title="T", metric="speed ratio", value=2.0, command="c", root=tmp_path)
    before = tables.benchmarks_page(records.load_records(tmp_path), docs=False)
    records.write_record("dqn", "x", title="T", metric="speed ratio", value=3.0, command="c", root=tmp_path)
    after = tables.benchmarks_page(records.load_records(tmp_path), docs=False)
    assert before != after and "**3.00×**" in after


def test_a_record_without_keys_is_refused(tmp_path):
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "bad.json").write_text(json.dumps({"id": "g/bad", "value": 1}))
    with pytest.raises(ValueError, match="missing keys"):
        records.load_records(tmp_path)


def test_table_blocks_are_filled():
    recs = records.load_records()
    text = "a\n<!-- table:group:dqn -->\nold\n<!-- /table -->\nb\n"
    out = tables.fill_blocks(text, recs, "")
    assert "old" not in out and "DQN vs SB3 DQN" in out and out.startswith("a\n") and out.endswith("b\n")


def test_command_line_is_the_script_without_record(monkeypatch):
    monkeypatch.setattr(sys, "argv", [str(ROOT / "benchmarks" / "dqn_vs_sb3.py"), "--task", "pong",
                                      "--record", "--seeds", "0"])
    assert records.command_line() == ("OMP_NUM_THREADS=1 .venv/bin/python benchmarks/dqn_vs_sb3.py "
                                      "--task pong --seeds 0")
