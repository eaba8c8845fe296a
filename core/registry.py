"""Every method once: name, family, rigs, result type, parameters.

The Blender panel, the operators and the command line are generated from this list, so a
method registered here appears everywhere. A family package (``core/stereo`` ...) registers
its methods on import; :func:`methods` imports the families on first use.

A method's ``run(capture, params, progress=None, cancelled=None)`` takes a
:class:`core.capture.Capture` and a dict of resolved parameters and returns a result from
``core/results.py``. Two-view stereo methods also have ``pair(left, right, min_disparity,
max_disparity, params, progress=None, cancelled=None) -> (H, W) float32`` disparity (NaN where
no estimate) for rectified image pairs.
"""

import importlib
from dataclasses import dataclass
from typing import Any, Callable, Optional

from .errors import RegistryError

#: Method families, each a subpackage of core that registers its methods on import.
FAMILIES = ("stereo", "multiview", "active", "photometric", "sfm", "surface")

#: Result kinds a method may return (``core/results.py``).
RESULT_KINDS = ("depth", "points", "voxels", "mesh", "normals", "cameras")

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


@dataclass(frozen=True)
class Param:
    """One parameter of a method.

    ``type`` is ``int``, ``float``, ``bool`` or ``str``; ``choices`` restricts a ``str``;
    ``min`` / ``max`` bound numbers (inclusive).
    """

    name: str
    type: type
    default: Any
    help: str
    min: Optional[float] = None
    max: Optional[float] = None
    choices: Optional[tuple] = None

    def coerce(self, value, method="method"):
        """Convert ``value`` (a Python value or a command-line string) and check its range."""
        where = f"{method}: parameter {self.name}"
        if self.type is bool:
            if isinstance(value, bool):
                v = value
            elif isinstance(value, str) and value.lower() in _TRUE + _FALSE:
                v = value.lower() in _TRUE
            elif isinstance(value, int) and value in (0, 1):
                v = bool(value)
            else:
                raise RegistryError(f"{where} must be true or false, got {value!r}")
        elif self.type in (int, float):
            if isinstance(value, bool):
                raise RegistryError(f"{where} must be a number, got {value!r}")
            try:
                v = self.type(float(value)) if self.type is float else _to_int(value)
            except (TypeError, ValueError):
                raise RegistryError(f"{where} must be {'an integer' if self.type is int else 'a number'}, "
                                    f"got {value!r}") from None
            if v != v:  # NaN
                raise RegistryError(f"{where} must be a number, got NaN")
            if self.min is not None and v < self.min:
                raise RegistryError(f"{where} = {v} is below its minimum {self.min}")
            if self.max is not None and v > self.max:
                raise RegistryError(f"{where} = {v} is above its maximum {self.max}")
        else:
            v = str(value)
            if self.choices and v not in self.choices:
                raise RegistryError(f"{where} = {v!r} is not one of {', '.join(self.choices)}")
        return v

    def to_json(self):
        d = {"name": self.name, "type": self.type.__name__, "default": self.default,
             "help": self.help}
        for k in ("min", "max"):
            if getattr(self, k) is not None:
                d[k] = getattr(self, k)
        if self.choices:
            d["choices"] = list(self.choices)
        return d


def _to_int(value):
    f = float(value)
    if f != int(f):
        raise ValueError(value)
    return int(f)


class _Parameters:
    """What a method and a step share: a ``name`` and a ``params`` tuple of :class:`Param`."""

    def _owner(self):  # in messages: "method ssd has no parameter ..."
        return f"method {self.name}"

    def _where(self):  # in messages: "ssd: parameter window must be ..."
        return self.name

    def param(self, name):
        for p in self.params:
            if p.name == name:
                return p
        raise RegistryError(f"{self._owner()} has no parameter {name!r}; its parameters are "
                            f"{', '.join(p.name for p in self.params) or 'none'}")

    def resolve(self, overrides=None):
        """Defaults updated by ``overrides`` (name -> value or string), each checked."""
        values = {p.name: p.default for p in self.params}
        for name, value in (overrides or {}).items():
            values[name] = self.param(name).coerce(value, self._where())
        return values


@dataclass(frozen=True)
class Method(_Parameters):
    """A registered reconstruction method."""

    name: str
    family: str
    rigs: tuple
    result: str
    params: tuple
    run: Callable
    summary: str
    pair: Optional[Callable] = None
    label: str = ""

    def check_rig(self, rig):
        if rig not in self.rigs:
            raise RegistryError(f"method {self.name} does not fit rig {rig!r}; it works with "
                                f"rig {', '.join(self.rigs)}. Methods for {rig!r}: "
                                f"{', '.join(m.name for m in methods(rig=rig)) or 'none yet'}")

    def to_json(self):
        return {"name": self.name, "label": self.label or self.name, "family": self.family,
                "rigs": list(self.rigs), "result": self.result, "summary": self.summary,
                "pair": self.pair is not None,
                "params": [p.to_json() for p in self.params]}


@dataclass(frozen=True)
class Step(_Parameters):
    """A step applied to results rather than to a capture: a fusion method (``tsdf``,
    ``poisson``) of ``scan --fuse``, ``reconstruct --fuse``, the operator's Fuse and
    ``scanlab mesh``. Its parameters are listed like a method's.

    ``job_defaults`` are the values a scan or reconstruction uses where they differ from the
    parameters' own defaults (the defaults of ``scanlab mesh`` and of the core functions).
    """

    name: str
    kind: str
    params: tuple
    summary: str
    job_defaults: tuple = ()

    def _owner(self):
        return f"{self.kind} {self.name}"

    _where = _owner

    def to_json(self):
        return {"name": self.name, "kind": self.kind, "summary": self.summary,
                "job_defaults": dict(self.job_defaults),
                "params": [p.to_json() for p in self.params]}


_METHODS = {}
_RIGS = {}
_STEPS = {}
_NEEDS = {}
_COVERAGE = {}
_loaded = False


def register(method):
    """Add ``method`` (a :class:`Method`); a second method of the same name is an error."""
    if method.name in _METHODS and _METHODS[method.name] is not method:
        raise RegistryError(f"method {method.name!r} is registered twice")
    if method.result not in RESULT_KINDS:
        raise RegistryError(f"method {method.name!r}: result {method.result!r} is not one of "
                            f"{RESULT_KINDS}")
    _METHODS[method.name] = method
    return method


def register_step(step):
    """Add a :class:`Step` (a fusion method ...); a second step of the same name is an error."""
    if step.name in _STEPS and _STEPS[step.name] is not step:
        raise RegistryError(f"step {step.name!r} is registered twice")
    _STEPS[step.name] = step
    return step


def steps(kind=None):
    """Registered steps (in registration order), optionally only those of ``kind``."""
    _ensure_loaded()
    return [s for s in _STEPS.values() if kind is None or s.kind == kind]


def step(name):
    """The step called ``name``; an unknown name lists the known ones."""
    return _lookup(_STEPS, name, "step")


def _lookup(table, name, what):
    _ensure_loaded()
    if not isinstance(name, str) or name not in table:
        raise RegistryError(f"unknown {what} {name!r}; known {what}s: "
                            f"{', '.join(sorted(table)) or 'none'}")
    return table[name]


def register_rig(kind, summary, params=()):
    """Declare a rig kind (its settings as :class:`Param`) so the CLI and panel can list it."""
    _RIGS[kind] = {"kind": kind, "summary": summary, "params": tuple(params)}


def register_needs(method, rig, settings=None, why="", coverage=None, limit=""):
    """Declare what ``method`` (``"*"``: every method of the rig) needs of a ``rig`` that
    captures for it (``core/rigs.py``); a second declaration for the same pair adds to the
    first.

    Parameters
    ----------
    settings : dict, optional
        Rig setting -> value the capture should use: ``x`` (needed: a different value set
        by hand is kept with a warning), ``(">=", x)`` (at least ``x``: a count or a
        resolution that may be higher) or ``("~", x)`` (a layout choice: a value set by hand
        replaces it without a warning).
    why : str
        One line printed with the choice ("reference spheres calibrate the lights").
    coverage : dict, optional
        The method's coverage rule on this rig, over the rig's default (:func:`coverage_rule`).
    limit : str, optional
        A quality number the plain command does not reach at a reasonable cost, and why;
        printed when the method runs.
    """
    need = _NEEDS.setdefault((method, rig), {"settings": {}, "why": "", "coverage": {},
                                             "limit": ""})
    need["settings"].update(settings or {})
    need["coverage"].update(coverage or {})
    need["why"] = "; ".join(x for x in (need["why"], why) if x)
    need["limit"] = limit or need["limit"]


def register_coverage(rig, rule):
    """How the viewpoints of ``rig`` decide what its methods recover (``core/coverage.py``):
    ``min_views``, ``reference``, ``min_emitters``, ``max_angle_deg``, ``silhouette``,
    ``from_hull``, ``tolerance``; a method's :func:`register_needs` ``coverage`` refines it."""
    _COVERAGE[rig] = dict(rule)


def capture_needs(method, rig):
    """What ``method`` (a name) needs of ``rig``: ``settings``, ``why``, ``coverage`` and
    ``limit`` (empty when it needs nothing beyond the rig's defaults); what is declared for
    every method of the rig (method ``"*"``) first, the method's own over it."""
    _ensure_loaded()
    need = {"settings": {}, "why": "", "coverage": {}, "limit": ""}
    for key in (("*", rig), (method, rig)):
        d = _NEEDS.get(key)
        if d:
            need["settings"].update(d["settings"])
            need["coverage"].update(d["coverage"])
            need["why"] = "; ".join(x for x in (need["why"], d["why"]) if x)
            need["limit"] = d["limit"] or need["limit"]
    return need


def coverage_rule(method, rig, params=None):
    """The coverage rule of ``method`` on ``rig`` (``core/coverage.py``).

    The rig's rule, the method's declared one over it; a value given as a string names one of
    the method's parameters, read from ``params`` (resolved; default: the defaults).

    Returns
    -------
    dict
        ``min_views``, ``reference``, ``min_emitters``, ``max_angle_deg``, ``silhouette``,
        ``from_hull``, ``tolerance``.
    """
    _ensure_loaded()
    rule = {"min_views": 1, "reference": False, "min_emitters": 0, "max_angle_deg": 80.0,
            "silhouette": False, "from_hull": False, "tolerance": 0.01}
    rule.update(_COVERAGE.get(rig, {}))
    rule.update(capture_needs(method, rig)["coverage"])
    values = get(method).resolve() if params is None else params
    for key, v in list(rule.items()):
        if isinstance(v, str):
            rule[key] = values[v]
    return rule


def fit_rig(method, kind, by_hand):
    """The rig settings a capture for ``method`` uses, and what was chosen for it.

    Parameters
    ----------
    method : str
    kind : str
        The rig kind.
    by_hand : dict
        Settings the user set (checked values): they are kept whatever the method needs.

    Returns
    -------
    settings : dict
        ``by_hand`` with the method's needs added where the user set nothing.
    chosen : dict
        The settings added for the method (setting -> value).
    warnings : list of str
        One line per setting set by hand that does not give the method what it needs.
    """
    need = capture_needs(method, kind)
    params = {p.name: p for p in rig(kind)["params"]}
    settings, chosen, warnings, same = dict(by_hand), {}, [], {}
    for name, want in need["settings"].items():
        at_least = isinstance(want, tuple) and want[:1] == (">=",)
        preferred = isinstance(want, tuple) and want[:1] == ("~",)
        value = want[1] if at_least or preferred else want
        if name in by_hand:
            have = by_hand[name]
            ok = preferred or (have >= value if at_least else have == value)
            if not ok:
                warnings.append(f"rig {kind}: {name}={have} was set by hand, kept; {method} "
                                f"needs {name}{'>=' if at_least else '='}{value}"
                                f"{' (' + need['why'] + ')' if need['why'] else ''}")
            continue
        default = params[name].default
        if (at_least and default >= value) or (not at_least and default == value):
            same[name] = value
            continue
        settings[name] = chosen[name] = value
    if chosen:  # the layout in full, also the values that happen to be the defaults
        chosen.update(same)
        settings.update(same)
    return settings, chosen, warnings


def _ensure_loaded():
    global _loaded
    if _loaded:
        return
    _loaded = True
    importlib.import_module(f"{__package__}.rigs")
    for family in FAMILIES:
        try:
            importlib.import_module(f"{__package__}.{family}")
        except ModuleNotFoundError as err:
            if err.name != f"{__package__}.{family}":
                raise


def methods(family=None, rig=None):
    """Registered methods, optionally only those of ``family`` or fitting ``rig``."""
    _ensure_loaded()
    # in FAMILIES order, then registration order, whichever family a caller imported first
    # (the panel, the --set reference and shared operator properties depend on the order)
    rank = {f: i for i, f in enumerate(FAMILIES)}
    ordered = sorted(_METHODS.values(), key=lambda m: rank.get(m.family, len(rank)))
    return [m for m in ordered
            if (family is None or m.family == family) and (rig is None or rig in m.rigs)]


def get(name):
    """The method called ``name``; an unknown name lists the known ones."""
    return _lookup(_METHODS, name, "method")


def rigs():
    """Declared rig kinds: kind -> {"kind", "summary", "params"}."""
    _ensure_loaded()
    return dict(_RIGS)


def rig(kind):
    _ensure_loaded()
    if not isinstance(kind, str) or kind not in _RIGS:
        raise RegistryError(f"unknown rig {kind!r}; known rigs: {', '.join(sorted(_RIGS))}")
    return _RIGS[kind]


def to_json():
    """The whole registry as JSON-ready data (``scanlab methods --json``)."""
    return {"methods": [m.to_json() for m in methods()],
            "rigs": [{"kind": r["kind"], "summary": r["summary"],
                      "params": [p.to_json() for p in r["params"]]} for r in rigs().values()],
            "steps": [s.to_json() for s in steps()]}
