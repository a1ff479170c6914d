"""The method registry: every grasp generator (DGTR, baselines, the dataset's own
grasps, a user's own) is a :class:`~dgtr.learning.method.GraspMethod` found by name.

A method's name is written once, where it is registered; the class, its training recipe
(``bench train NAME``), its checkpoints' method name and its shipped weights all take it
from there. Three ways in, looked up in this order:

1. In-process: ``@register("name")`` on the class, or ``register_lazy("name",
   "module:Class")`` so heavy dependencies load only when the method is used.
2. Installed packages: an entry point in the group :data:`ENTRY_POINT_GROUP`
   (``dgtr_bench.methods``). This project's own methods are registered that way, in its
   ``pyproject.toml``; a package of yours does the same::

       [project.entry-points."dgtr_bench.methods"]
       mymethod = "my_package.grasping:MyMethod"

   A name that collides with an in-process one (with another target) is an error.
3. Anything importable: the spec ``module:Class`` itself (``--methods my.module:MyMethod``).

And ``file:PATH``: grasps predicted by any other code, read from a file or folder (the
method registered as ``file``; default label ``file-<stem of PATH>``).

And the judge canaries, registered here in-process (:data:`CONTROLS`; they are part of
the harness, like ``validate-judge`` whose controls they are, not a method a package
provides): ``control:palm-offset[=M]``, ``control:open-hand``, ``control:other-object``
(:mod:`bench.controls`). ``=VALUE`` on such a spec sets the class's
``spec_option`` (``control:palm-offset=0.03``: ``offset=0.03``); the default label is
the spec with ``:`` and ``=`` written ``-`` (``control-palm-offset-0.03``).

An unknown name raises with close matches and the full list.

On the command line a method is ``[LABEL=]SPEC``: ``LABEL`` names its rows in the
tables and its options, ``--method-arg LABEL.KEY=VALUE`` (default label: the spec, or
the class name for ``module:Class``); :func:`parse_method_specs` reads both. The same
method may appear twice under two labels with different options; a label twice is an
error.
"""
from __future__ import annotations

import ast
import difflib
import importlib
import inspect
import re
from pathlib import PurePath
from typing import NamedTuple

from dgtr.learning.method import ENTRY_POINT_GROUP, GraspMethod, MethodError, MethodUsageError, installed_methods
from dgtr.errors import BenchError

__all__ = ["register", "register_lazy", "get_method_class", "build_method", "check_method_options", "available_methods",
           "parse_method_specs", "parse_value", "MethodSpec", "ENTRY_POINT_GROUP", "get_recipe", "trainable_methods",
           "CONTROLS", "CONTROL_PREFIX", "split_control"]

FILE_PREFIX = "file:"  # file:PATH, predictions written elsewhere (the method registered as "file")
FILE_METHOD = "file"
CONTROL_PREFIX = "control:"  # the judge canaries, control:NAME[=VALUE]
#: the judge canaries' names -> their classes (registered below, in-process)
CONTROLS = {"control:palm-offset": "bench.controls:PalmOffset",
            "control:open-hand": "bench.controls:OpenHand",
            "control:other-object": "bench.controls:OtherObject"}
_LABEL = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")

_REGISTRY: dict[str, type[GraspMethod] | str] = {}


def _add(name: str, entry) -> None:
    if name in _REGISTRY and _REGISTRY[name] != entry:
        raise MethodError(f"method name {name!r} is already registered to {_REGISTRY[name]!r}")
    _REGISTRY[name] = entry


def register(*names: str):
    """Class decorator: register a :class:`GraspMethod` subclass under ``names``."""
    if not names:
        raise ValueError("register: give at least one name")

    def deco(cls):
        if not (isinstance(cls, type) and issubclass(cls, GraspMethod)):
            raise TypeError(f"register: {cls!r} is not a GraspMethod subclass")
        for n in names:
            _add(n, cls)
        cls.name = names[0]
        return cls

    return deco


def register_lazy(name: str, target: str) -> None:
    """Register ``"module:Class"`` without importing it."""
    if ":" not in target:
        raise ValueError(f"register_lazy: target must be 'module:object', got {target!r}")
    _add(name, target)


for _name, _target in CONTROLS.items():
    register_lazy(_name, _target)


def available_methods() -> list[str]:
    """Registered and installed method names (``file`` shown as ``file:PATH``)."""
    return sorted({FILE_PREFIX + "PATH" if n == FILE_METHOD else n for n in set(_REGISTRY) | set(installed_methods())})


def _import(target: str, what: str) -> type[GraspMethod]:
    module, _, obj = target.partition(":")
    try:
        cls = importlib.import_module(module)
        for part in obj.split("."):
            cls = getattr(cls, part)
    except ModuleNotFoundError as e:
        raise MethodUsageError(f"{what}: cannot import module {e.name!r} (from {target!r})") from None
    except AttributeError:
        raise MethodUsageError(f"{what}: module {module!r} has no {obj!r}") from None
    if not (isinstance(cls, type) and issubclass(cls, GraspMethod)):
        raise MethodUsageError(f"{what}: {target} is not a GraspMethod subclass")
    return cls


def _target(entry) -> str:
    """``"module:Class"`` of a registry entry (a class or a lazy string)."""
    return entry if isinstance(entry, str) else f"{entry.__module__}:{entry.__qualname__}"


def split_control(spec: str) -> tuple[str, str | None]:
    """``"control:palm-offset=0.03"`` -> ``("control:palm-offset", "0.03")``; a spec
    without ``=VALUE`` -> ``(spec, None)``."""
    name, eq, value = spec.partition("=")
    return (name, value) if eq else (spec, None)


def get_method_class(spec: str) -> type[GraspMethod]:
    """The class for a registered name, an entry point's name, ``file:PATH``
    (the method registered as ``file``), ``control:NAME[=VALUE]`` or ``module:Class``."""
    if spec.startswith(FILE_PREFIX):
        spec = FILE_METHOD
    if spec.startswith(CONTROL_PREFIX):
        spec = split_control(spec)[0]
        if spec not in CONTROLS:
            close = difflib.get_close_matches(spec, list(CONTROLS), n=1)
            raise MethodUsageError(f"unknown judge control {spec!r}." + (f" Did you mean {close[0]}?" if close else "")
                                   + f" Available: {', '.join(CONTROLS)}")
    if ":" in spec and spec not in _REGISTRY:
        return _import(spec, f"method {spec!r}")
    entry = _REGISTRY.get(spec)
    targets = installed_methods().get(spec, [])
    if len(targets) > 1:
        both = " | ".join(f"{value} (package {dist})" for value, dist in targets)
        raise MethodUsageError(f"method {spec!r}: installed entry points ({ENTRY_POINT_GROUP}) collide: {both}; "
                               "rename one")
    installed = targets[0][0] if targets else None
    if installed is not None:
        if entry is not None and _target(entry) != installed:
            raise MethodUsageError(f"method {spec!r}: the entry point {installed!r} ({ENTRY_POINT_GROUP}) collides "
                              f"with the built-in {_target(entry)!r}; rename one")
        entry = entry or installed
    if entry is None:
        close = difflib.get_close_matches(spec, available_methods(), n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise MethodUsageError(f"unknown method {spec!r}.{hint} Available: {', '.join(available_methods())} "
                          "(or module:Class)")
    if isinstance(entry, str):
        entry = _import(entry, f"method {spec!r}")
        if spec in _REGISTRY:
            _REGISTRY[spec] = entry
    if "name" not in entry.__dict__:
        entry.name = spec
    return entry


def get_recipe(name: str):
    """The training recipe ``bench train NAME`` runs: the recipe of the method registered
    as ``name``, or a component recipe one of them declares (``components``, e.g. the
    ContactNet that GraspTTA and UniDexGrasp share). Raises with the trainable names."""
    trainable = trainable_methods()
    if name not in trainable and name in available_methods():
        raise MethodUsageError(f"method {name!r} has no training recipe (nothing of it is learned). "
                               f"Trainable: {', '.join(trainable)}")
    if name not in trainable:
        close = difflib.get_close_matches(name, list(trainable), n=3)
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise MethodUsageError(f"nothing to train under {name!r}.{hint} Trainable: {', '.join(trainable)}")
    return trainable[name]


def trainable_methods() -> dict[str, object]:
    """name -> recipe, for every registered method with a ``recipe`` and every component
    recipe (importing each method's module)."""
    out = {}
    for name in available_methods():
        if name.startswith(FILE_PREFIX):
            continue
        cls = get_method_class(name)
        recipe = getattr(cls, "recipe", None)
        if recipe is not None:
            out[name] = recipe.named(name)
        for comp in getattr(cls, "components", ()):
            out[comp.name] = comp
    return dict(sorted(out.items()))


def _scalar_type(annotation) -> tuple[str, bool]:
    """A constructor parameter's annotation -> (``bool`` / ``int`` / ``float`` / ``str`` or
    ``""`` when not one of those, whether ``None`` is allowed)."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")
    parts = [p.strip() for p in text.split("|")]
    optional = "None" in parts
    rest = [p for p in parts if p != "None"]
    return (rest[0] if len(rest) == 1 and rest[0] in ("bool", "int", "float", "str") else ""), optional


def check_method_options(spec: str, options: dict | None = None) -> type[GraspMethod]:
    """Check ``options`` for ``spec`` without building it (no checkpoint is read): the
    names against the constructor's parameters (an unknown or missing one is an error
    naming the accepted ones), the values of its ``bool`` / ``int`` / ``float`` / ``str``
    parameters against their annotations, then the class's own
    :meth:`~dgtr.learning.method.GraspMethod.check_options`. Returns the class."""
    return _checked(spec, options)[0]


def _checked(spec: str, options: dict | None) -> tuple[type[GraspMethod], dict]:
    """:func:`check_method_options`'s work: ``(class, the constructor's options)``, the
    ``file:`` path and a ``control:NAME=VALUE``'s value among them."""
    from dgtr.learning.method import typed

    cls = get_method_class(spec)
    options = dict(options or {})
    if spec.startswith(FILE_PREFIX):
        if "path" in options:
            raise MethodUsageError(f"method {spec!r}: the path is the spec itself; drop the path option")
        if not spec[len(FILE_PREFIX):]:
            raise MethodUsageError("method 'file:': give the predictions' path, file:PATH")
        options = {"path": spec[len(FILE_PREFIX):], **options}
    if spec.startswith(CONTROL_PREFIX) and split_control(spec)[1] is not None:
        options = _control_value(spec, cls, options)
    signature = inspect.signature(cls.__init__).parameters
    params = [p for n, p in signature.items() if n not in ("self", "dataset")
              and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]
    accepted = [p.name for p in params]
    takes_any = any(p.kind is p.VAR_KEYWORD for p in signature.values())
    unknown = sorted(set(options) - set(accepted)) if not takes_any else []
    if unknown or "dataset" in options:
        raise MethodUsageError(f"method {spec!r}: unknown option(s) {', '.join(unknown or ['dataset'])}; "
                               f"it accepts {', '.join(accepted) or 'none'}")
    missing = [p.name for p in params if p.default is p.empty and p.name not in options]
    if missing:
        raise MethodUsageError(f"method {spec!r}: missing option(s) {', '.join(missing)} "
                               f"(give them as --method-arg LABEL.{missing[0]}=VALUE)")
    for p in params:
        if p.name in options:
            kind, optional = _scalar_type(p.annotation)
            if kind and not (optional and options[p.name] is None):
                try:
                    typed(options[p.name], kind, where=p.name)
                except MethodError as e:  # a bad value on the command line: a usage error
                    raise MethodUsageError(f"method {spec!r}: {e}") from None
    cls.check_options({k: v for k, v in options.items() if k not in accepted})
    return cls, options


def build_method(spec: str, options: dict | None = None, *, dataset=None) -> GraspMethod:
    """Instantiate ``spec`` with ``options`` (its constructor's keyword arguments; an
    unknown option is an error naming the accepted ones). ``dataset`` goes to methods
    that declare ``needs_dataset``."""
    cls, options = _checked(spec, options)
    kwargs = dict(options)
    if cls.needs_dataset:
        if dataset is None:
            raise MethodUsageError(f"method {spec!r} needs the evaluated dataset")
        kwargs["dataset"] = dataset
    try:
        method = cls(**kwargs)
    except BenchError as e:  # keep its class (and so its exit code), add which method
        raise type(e)(f"method {spec!r}: {e}") from None
    except (TypeError, ValueError, OSError) as e:
        raise MethodError(f"method {spec!r}: {e}") from None
    method.options = options
    if ":" in spec or cls.name == GraspMethod.name:
        method.name = spec
    return method


def _control_value(spec: str, cls: type[GraspMethod], options: dict) -> dict:
    """``options`` with the option that ``control:NAME=VALUE`` sets (the class's
    ``spec_option``)."""
    name, value = split_control(spec)
    option = getattr(cls, "spec_option", None)
    if option is None:
        raise MethodUsageError(f"method {spec!r}: {name} takes no =VALUE")
    if option in options:
        raise MethodUsageError(f"method {spec!r}: {option} is given twice (=VALUE and --method-arg)")
    return {option: parse_value(value), **options}


class MethodSpec(NamedTuple):
    """One ``--methods`` entry: its label, spec and constructor options."""

    label: str
    spec: str
    options: dict


def parse_value(value: str):
    """A command-line value: a Python literal where it parses (``3``, ``False``,
    ``'cuda'``), TOML's ``true`` / ``false`` (any case) as booleans, else the bare string
    (``--method-arg``, ``bench run --set``). ``false`` was once the string ``'false'``,
    which a boolean option took as true."""
    try:
        return ast.literal_eval(value)
    except (ValueError, SyntaxError):
        pass
    word = value.strip().lower()
    if word in ("true", "false"):
        return word == "true"
    return value


def parse_method_specs(methods: str, method_args: list[str] | None = None) -> list[MethodSpec]:
    """``"gt,dgtr,mine=my.mod:Cls"`` and ``["dgtr.checkpoint=PATH", "mine.k=3"]`` ->
    ``MethodSpec`` s in order. Values are Python literals where they parse, strings
    otherwise. Duplicate labels, malformed entries and options for no listed label raise."""
    out: list[MethodSpec] = []
    seen: dict[str, MethodSpec] = {}
    for raw in methods.split(","):
        item = raw.strip()
        if not item:
            continue
        label, eq, spec = item.partition("=")
        if eq and item.startswith((FILE_PREFIX, CONTROL_PREFIX)) and not _LABEL.match(label.strip()):
            eq = ""  # file:PATH whose path holds '=', control:NAME=VALUE: no label
        if not eq:
            spec = item
            if item.startswith(FILE_PREFIX):
                stem = re.sub(r"[^A-Za-z0-9_.\-]", "_", PurePath(item[len(FILE_PREFIX):]).stem) or "predictions"
                label = f"file-{stem}"
            elif item.startswith(CONTROL_PREFIX):
                label = re.sub(r"[^A-Za-z0-9_.\-]", "-", item)
            else:
                label = item.rpartition(":")[2].rpartition(".")[2] if ":" in item else item
        label, spec = label.strip(), spec.strip()
        if not spec or not _LABEL.match(label):
            raise MethodUsageError(f"--methods {item!r}: expected [LABEL=]NAME or [LABEL=]module:Class "
                              "(a label is letters, digits, _ . -)")
        if label in seen:
            raise MethodUsageError(f"--methods: {label!r} is listed twice; give the second a label of its own "
                              f"(e.g. {label}2={spec})")
        seen[label] = MethodSpec(label, spec, {})
        out.append(seen[label])
    if not out:
        raise MethodUsageError("--methods: give at least one method")
    for arg in method_args or []:
        key, eq, value = arg.partition("=")
        label, dot, option = key.rpartition(".")
        if not eq or not dot or not label or not option:
            raise MethodUsageError(f"--method-arg {arg!r}: expected LABEL.KEY=VALUE")
        if label not in seen:
            raise MethodUsageError(f"--method-arg {arg!r}: no method labelled {label!r} in --methods "
                              f"({', '.join(seen)})")
        if option in seen[label].options:
            raise MethodUsageError(f"--method-arg {arg!r}: {label}.{option} is given twice")
        seen[label].options[option] = parse_value(value)
    return out
