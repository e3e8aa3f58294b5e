"""Registries of interchangeable methods (hazard detectors, site finders, site selectors).

A method is one class that names itself (a ``name`` class attribute) and registers
itself where it is defined, with the registry's `Registry.register` as its decorator.
Whoever builds a method looks its name up (`Registry.lookup`), and whoever validates
a name asks the registry which names there are, so adding a method is adding its class.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Generic, TypeVar

T = TypeVar("T", bound=type)


class Registry(Generic[T]):
    """The classes of one kind of method, by name, in the order they registered.

    Iterating gives the names, and ``name in registry`` asks whether one is registered.

    Args:
        kind: what the methods are (``"detector"``), named in errors.
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._classes: dict[str, T] = {}

    def register(self, cls: T) -> T:
        """Class decorator: register ``cls`` under its ``name`` attribute (once)."""
        name = getattr(cls, "name", None)
        if not isinstance(name, str) or not name:
            raise TypeError(f"a {self.kind} class needs a non-empty str name, got {name!r}")
        if name in self._classes:
            raise ValueError(f"{self.kind} {name!r} is registered twice")
        self._classes[name] = cls
        return cls

    def unregister(self, name: str) -> None:
        """Remove a registered class (a test's own method, in its teardown)."""
        del self._classes[name]

    def lookup(self, name: str) -> T:
        """The class registered under ``name``.

        Raises:
            ValueError: an unknown name; the message lists the registered ones.
        """
        try:
            return self._classes[name]
        except (KeyError, TypeError):
            raise ValueError(
                f"unknown {self.kind} {name!r} (one of {', '.join(self._classes)})"
            ) from None

    def names(self) -> tuple[str, ...]:
        """The registered names, in registration order."""
        return tuple(self._classes)

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._classes))

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._classes

    def __len__(self) -> int:
        return len(self._classes)
