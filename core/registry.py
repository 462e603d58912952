"""One small registry type: world models and agents are chosen by name through it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T", bound=type)


class Registry(Generic[T]):
    """Classes registered under names, with clear errors that list what is known.

    Args:
        kind: what is registered, for error messages ("world model", "agent").
        load_builtins: called once before the first lookup, to import the modules that register
            the built-in classes.
    """

    def __init__(self, kind: str, load_builtins: Callable[[], object] | None = None):
        self.kind = kind
        self._load_builtins = load_builtins
        self._classes: dict[str, T] = {}

    def register(self, name: str) -> Callable[[T], T]:
        """Class decorator: register under ``name`` and set the class's ``name`` attribute."""

        def decorate(cls: T) -> T:
            if name in self._classes and self._classes[name] is not cls:
                raise ValueError(f"{self.kind} {name!r} is already registered")
            cls.name = name
            self._classes[name] = cls
            return cls

        return decorate

    def names(self) -> list[str]:
        """Every registered name, sorted."""
        if self._load_builtins is not None:
            loader, self._load_builtins = self._load_builtins, None
            loader()
        return sorted(self._classes)

    def get(self, name: str) -> T:
        """The class registered as ``name``.

        Raises:
            KeyError: naming the registered classes.
        """
        names = self.names()
        if name not in self._classes:
            raise KeyError(f"unknown {self.kind} {name!r}; registered: {', '.join(names)}")
        return self._classes[name]
