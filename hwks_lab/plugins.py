"""Plugin registries: built-in classes merged with third-party entry points.

Modelled on xarray's backend registry. A registry holds *classes*; ``get(name, **params)``
builds an instance. Third-party packages add plugins through the entry-point groups
``hwks_lab.descriptors`` and ``hwks_lab.correspondences``; notebooks add them at run time
with ``register()``. Rules:

- an unknown name raises :class:`~hwks_lab.errors.PluginError` listing what is installed;
- a plugin whose entry point fails to load warns and is skipped (the import never breaks);
- a name that is already taken warns, and the first one wins (built-ins come first);
- ``register()`` never overrides a built-in (it raises), and ``refresh()`` re-reads the
  entry points.

Plugins follow scikit-learn's estimator contract: the constructor takes explicit keyword
parameters and stores them unchanged as attributes of the same name, so that every plugin
can be printed, compared, copied and swept over (see :class:`Plugin`).
"""

from __future__ import annotations

import copy
import inspect
import warnings
from importlib.metadata import entry_points
from typing import Any, Callable, Iterable

from .errors import PluginError


class Plugin:
    """Base class of descriptor and correspondence plugins (explicit, printable parameters)."""

    #: registry name, e.g. ``"hwks"``
    name: str = ""
    #: one-line description shown by ``available(details=True)``
    summary: str = ""

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        names = []
        for p in sig.parameters.values():
            if p.name == "self":
                continue
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                raise TypeError(f"{cls.__name__}.__init__ must take explicit keyword parameters")
            names.append(p.name)
        return names

    def get_params(self) -> dict[str, Any]:
        return {n: getattr(self, n) for n in self._param_names()}

    def set_params(self, **params) -> "Plugin":
        """A copy with some parameters changed (the original is unchanged)."""
        unknown = set(params) - set(self._param_names())
        if unknown:
            raise PluginError(
                f"{self.name}: unknown parameter(s) {sorted(unknown)}; "
                f"known: {self._param_names()}"
            )
        merged = {**self.get_params(), **params}
        return type(self)(**merged)

    def clone(self) -> "Plugin":
        return type(self)(**copy.deepcopy(self.get_params()))

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    def __eq__(self, other) -> bool:
        if type(self) is not type(other):
            return NotImplemented
        return _params_equal(self.get_params(), other.get_params())

    def __hash__(self) -> int:
        return hash((type(self).__name__, repr(self)))


def _params_equal(a: dict, b: dict) -> bool:
    import numpy as np

    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y)):
                return False
        elif x != y:
            return False
    return True


class Registry:
    """Built-in plugin classes plus those found in an entry-point group."""

    def __init__(self, group: str, kind: str, builtins: Callable[[], Iterable[type]]):
        self.group = group
        self.kind = kind  # "descriptor" or "correspondence", for messages
        self._builtins_factory = builtins
        self._plugins: dict[str, type] | None = None
        self._builtin_names: set[str] = set()
        self._runtime: dict[str, type] = {}

    # -- discovery -------------------------------------------------------------------
    def _load(self) -> dict[str, type]:
        if self._plugins is not None:
            return self._plugins
        plugins: dict[str, type] = {}
        for cls in self._builtins_factory():
            plugins[cls.name] = cls
        self._builtin_names = set(plugins)
        for ep in _entry_points(self.group):
            if ep.name in plugins:
                warnings.warn(
                    f"{self.kind} plugin {ep.name!r} from entry point {ep.value!r} is ignored: "
                    f"the name is already taken by {plugins[ep.name].__module__}."
                    f"{plugins[ep.name].__name__}",
                    RuntimeWarning,
                    stacklevel=3,
                )
                continue
            try:
                cls = ep.load()
                _check_plugin_class(cls, ep.name, self.kind)
            except Exception as exc:  # a broken plugin must not break hwks_lab
                warnings.warn(
                    f"{self.kind} plugin {ep.name!r} ({ep.value}) could not be loaded and is "
                    f"skipped: {type(exc).__name__}: {exc}",
                    RuntimeWarning,
                    stacklevel=3,
                )
                continue
            plugins[ep.name] = cls
        for name, cls in self._runtime.items():
            plugins.setdefault(name, cls)
        self._plugins = plugins
        return plugins

    def refresh(self) -> None:
        """Forget the cached listing; the next call re-reads the entry points."""
        self._plugins = None

    # -- public API ------------------------------------------------------------------
    def available(self) -> list[str]:
        """Names of every installed plugin, built-ins first."""
        plugins = self._load()
        builtin = [n for n in plugins if n in self._builtin_names]
        return builtin + sorted(n for n in plugins if n not in self._builtin_names)

    def classes(self) -> dict[str, type]:
        return dict(self._load())

    def get_class(self, name: str) -> type:
        plugins = self._load()
        key = name.lower() if isinstance(name, str) else name
        if key not in plugins:
            raise PluginError(
                f"unknown {self.kind} {name!r}; installed: {', '.join(self.available())}"
            )
        return plugins[key]

    def get(self, name: str, **params) -> Plugin:
        """Build the plugin ``name`` with ``params`` (plugin-specific keyword arguments)."""
        if isinstance(name, Plugin):
            return name.set_params(**params) if params else name
        cls = self.get_class(name)
        try:
            return cls(**params)
        except TypeError as exc:
            raise PluginError(
                f"{self.kind} {name!r}: bad parameters {params}: {exc}; "
                f"parameters: {cls._param_names()}"
            ) from None

    def register(self, cls: type, name: str | None = None) -> type:
        """Add a plugin class at run time (for notebooks). Built-ins cannot be overridden."""
        name = name or getattr(cls, "name", "")
        _check_plugin_class(cls, name, self.kind)
        plugins = self._load()
        if name in self._builtin_names:
            raise PluginError(f"{self.kind} {name!r} is built in and cannot be overridden")
        if name in plugins and plugins[name] is not cls:
            warnings.warn(
                f"{self.kind} {name!r} replaces the run-time or third-party plugin "
                f"{plugins[name].__module__}.{plugins[name].__name__}",
                RuntimeWarning,
                stacklevel=2,
            )
        if cls.name != name:
            cls.name = name
        self._runtime[name] = cls
        plugins[name] = cls
        return cls

    def unregister(self, name: str) -> None:
        if name in self._builtin_names:
            raise PluginError(f"{self.kind} {name!r} is built in and cannot be removed")
        self._runtime.pop(name, None)
        if self._plugins is not None:
            self._plugins.pop(name, None)


def _entry_points(group: str):
    try:
        return list(entry_points(group=group))
    except TypeError:  # Python < 3.10 style
        return list(entry_points().get(group, []))


def _check_plugin_class(cls, name: str, kind: str) -> None:
    if not (isinstance(cls, type) and issubclass(cls, Plugin)):
        raise TypeError(f"{kind} plugin {name!r} must be a subclass of hwks_lab.plugins.Plugin")
    if not name or not isinstance(name, str):
        raise TypeError(f"{kind} plugin {cls!r} needs a non-empty string name")
    cls._param_names()  # raises on **kwargs constructors
