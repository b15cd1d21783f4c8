"""The package's top level: its names load when first used, each the module's own."""

from __future__ import annotations

import importlib

import pytest

import ebnn_rl


@pytest.mark.parametrize("name", ebnn_rl.__all__)
def test_every_exported_name_is_its_modules_own(name):
    value = getattr(ebnn_rl, name)
    module = importlib.import_module(ebnn_rl._WHERE[name])
    assert value is (module if module.__name__ == f"ebnn_rl.{name}" else getattr(module, name))
    assert value is getattr(importlib.import_module("ebnn_rl"), name)  # from ebnn_rl import name


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        ebnn_rl.nope  # noqa: B018
    assert "LocalQuadraticQ" in dir(ebnn_rl)
