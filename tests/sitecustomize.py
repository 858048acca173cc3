"""Run by Python at the start of every process the tests start (conftest puts this folder first on their
PYTHONPATH): once the process imports metaworld, its benchmarks reuse the session's goal draws (``goal_draws``).
metaworld is not imported here, so a process that never uses it starts as fast as before."""

import importlib.abc
import importlib.util
import os
import sys

from goal_draws import FOLDER_VARIABLE, keep_draws


class _KeepDrawsOnImport(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "metaworld":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        execute = spec.loader.exec_module

        def exec_module(module):
            execute(module)
            keep_draws(module, os.environ[FOLDER_VARIABLE])

        spec.loader.exec_module = exec_module
        return spec


if os.environ.get(FOLDER_VARIABLE):
    sys.meta_path.insert(0, _KeepDrawsOnImport())
