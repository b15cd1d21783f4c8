"""Every figure in the README's results section is computed, not typed: the block between its
markers is what ``recipes/studies/readme.py`` computes from the committed per-run curves today
(editing one figure by hand, or a curve file alone, fails here)."""

from __future__ import annotations

import pytest

from recipes.studies import readme


def test_the_readmes_results_block_is_recomputed_from_the_committed_curves():
    text = readme.README.read_text()
    assert readme.current_block(text) == readme.block(), (
        "README.md's results block has drifted from the committed curves: run python recipes/studies/readme.py --write"
    )


def test_the_block_is_replaced_whole_and_refused_without_its_markers():
    new = readme.BEGIN + "\nfresh\n" + readme.END
    assert readme.replace_block(f"a\n{readme.BEGIN}\nold\n{readme.END}\nb", new) == f"a\n{new}\nb"
    with pytest.raises(ValueError, match="markers"):
        readme.replace_block("no block here", new)
