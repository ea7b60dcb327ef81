"""The examples in the package's docstrings run and print what they say (torchmetrics' habit: an
example that can rot is a test). Every module of ``sceneadapt`` but ``__main__`` is searched; each one
with examples is one test."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import sceneadapt

FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _modules_with_examples() -> list[str]:
    finder = doctest.DocTestFinder()
    names = []
    for info in pkgutil.walk_packages(sceneadapt.__path__, "sceneadapt."):
        if info.name.endswith(".__main__"):  # runs the CLI when imported
            continue
        module = importlib.import_module(info.name)
        if any(t.examples for t in finder.find(module, module.__name__)):
            names.append(info.name)
    return sorted(names)


MODULES = _modules_with_examples()


def test_the_package_has_examples():
    assert len(MODULES) >= 6, MODULES  # the count when this test was written


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=FLAGS, report=True)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} failed (output above)"
