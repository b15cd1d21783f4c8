"""The benchmark scripts under tests/benchmarks/ are run by hand, not by the suite: these checks
keep them runnable (every script imports; bench_td3's config is the recipe's own, whose
hand-written copy once fell behind ``env.frame_skip`` and stopped the script)."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest
from omegaconf import OmegaConf

BENCHMARKS = Path(__file__).parent / "benchmarks"
SCRIPTS = sorted(p.stem for p in BENCHMARKS.glob("bench_*.py"))


@pytest.fixture(autouse=True)
def on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))  # the scripts import their siblings, as when run from there


@pytest.mark.parametrize("name", SCRIPTS)
def test_script_imports_and_has_main(name):
    module = importlib.import_module(name)
    assert callable(module.main), f"{name}.py has no main()"


def test_bench_td3_times_the_recipes_own_config():
    bench = importlib.import_module("bench_td3")
    cfg = bench.recipe_config()
    recipe = OmegaConf.load(Path(__file__).parents[1] / "recipes" / "config" / "td3" / "td3_ebnn.yaml")
    assert cfg.env.name == "navigation" and set(cfg.network) == set(recipe.network)  # the default task
    assert cfg.exploration.sigma == 0.3 and cfg.network == recipe.network
    env = bench.make_env(cfg, 0)  # the call the old hand-written config failed
    assert env.observation_spec["observation"].shape[-1] == 4
    env.close()


def test_scripts_found():
    assert {"bench_td3", "bench_update", "bench_learners"} <= set(SCRIPTS), SCRIPTS


def test_bench_update_compares_compiled_with_compiled_and_eager_with_eager():
    bench = importlib.import_module("bench_update")
    times = {("DQN", False): [2.0e-3], ("DQN", True): [1.0e-3], ("EBNN", False): [4.0e-3], ("EBNN", True): [3.0e-3]}
    rows = bench.ratio_table(times, "DQN", ["DQN", "EBNN"]).splitlines()
    assert "eager / DQN eager" in rows[0] and "compiled / DQN compiled" in rows[0]
    assert rows[2].split()[-2:] == ["2.00", "3.00"]  # 4 / 2 eager, 3 / 1 compiled (not 3 / 2)


def test_every_benchmark_figure_in_the_docs_is_a_recorded_output():
    record = importlib.import_module("record")
    doc = record.DOC.read_text()
    assert set(record.quoted(doc)) == set(SCRIPTS), "docs/benchmarks.md quotes every benchmark, once"
    assert record.filled(doc) == doc, (
        "docs/benchmarks.md has drifted from tests/benchmarks/results/: python tests/benchmarks/record.py --fill"
    )


def test_a_recorded_block_is_replaced_whole(tmp_path, monkeypatch):
    record = importlib.import_module("record")
    monkeypatch.setattr(record, "RESULTS", tmp_path)
    (tmp_path / "bench_x.txt").write_text("$ python tests/benchmarks/bench_x.py\nratio 2.0x\n")
    doc = "intro\n<!-- bench: bench_x -->\nold figures, typed\n<!-- /bench -->\nafter\n"
    assert record.filled(doc) == "intro\n<!-- bench: bench_x -->\n```\n$ python tests/benchmarks/bench_x.py\n" \
        "ratio 2.0x\n```\n<!-- /bench -->\nafter\n"
    with pytest.raises(FileNotFoundError, match="bench_y"):
        record.filled("<!-- bench: bench_y -->\n<!-- /bench -->")
