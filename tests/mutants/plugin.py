"""pytest plugin of ``make mutants``: with ``SCANLAB_MUTANT=NAME`` the module of that mutant
(:mod:`tests.mutants.mutants`) is imported with its text replaced.

Load it with ``-p tests.mutants.plugin``; without the variable it does nothing.
"""

import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys

from .mutants import BY_NAME

PACKAGE = "scanlab"


class _MutatingLoader(importlib.machinery.SourceFileLoader):
    def __init__(self, fullname, path, mutant):
        super().__init__(fullname, path)
        self.mutant = mutant

    def get_code(self, fullname):  # never the cached bytecode of the original
        source = self.get_data(self.path).decode("utf-8")
        m = self.mutant
        count = source.count(m.old)
        if count != 1:
            raise RuntimeError(f"mutant {m.name}: its text occurs {count} times in {self.path} "
                               "(the code changed: update tests/mutants/mutants.py)")
        return compile(source.replace(m.old, m.new), self.path, "exec", dont_inherit=True)


class _Finder(importlib.abc.MetaPathFinder):
    def __init__(self, mutant):
        self.mutant = mutant
        self.target = f"{PACKAGE}.{mutant.module}"
        self.applied = False

    def find_spec(self, fullname, path, target=None):
        if fullname != self.target:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or not spec.origin:
            return None
        self.applied = True
        loader = _MutatingLoader(fullname, spec.origin, self.mutant)
        return importlib.util.spec_from_file_location(fullname, spec.origin, loader=loader)


_finder = None


def pytest_configure(config):
    global _finder
    name = os.environ.get("SCANLAB_MUTANT")
    if not name:
        return
    if name not in BY_NAME:
        raise RuntimeError(f"unknown mutant {name!r}; have {', '.join(BY_NAME)}")
    mutant = BY_NAME[name]
    if f"{PACKAGE}.{mutant.module}" in sys.modules:
        raise RuntimeError(f"mutant {name}: {mutant.module} was imported before the plugin")
    _finder = _Finder(mutant)
    sys.meta_path.insert(0, _finder)


def pytest_report_header(config):
    if _finder is not None:
        return f"mutant: {_finder.mutant.name} ({_finder.mutant.what})"


def pytest_sessionfinish(session, exitstatus):
    if _finder is not None and not _finder.applied:
        raise RuntimeError(f"mutant {_finder.mutant.name}: {_finder.target} was never imported")
