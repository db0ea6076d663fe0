"""Name -> loss factory registry, in the style of timm's model registry.

A config names a loss by a string (``loss: pairwise_log_l1``); :func:`get_loss` turns that name
into an ``nn.Module``. Users add their own losses with the :func:`register_loss` decorator.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import TypeVar

from torch import nn

__all__ = ["register_loss", "get_loss", "list_losses", "registered_name"]

LossFactory = Callable[..., nn.Module]
_FactoryT = TypeVar("_FactoryT", bound=LossFactory)

_LOSS_FACTORIES: dict[str, LossFactory] = {}


def register_loss(name: str) -> Callable[[_FactoryT], _FactoryT]:
    """Decorator that registers a loss class (or a function returning an ``nn.Module``) as ``name``.

    The loss must implement ``forward(log_pred, gt, mask=None) -> Tensor`` (a scalar) with
    ``log_pred`` the natural log of depth in metres and ``gt`` the ground truth in metres.
    ``name`` must be a non-empty identifier-like string without dots (it becomes a key of an
    ``nn.ModuleDict`` and of the logged terms); registering a taken name raises ``ValueError``.
    """
    if not isinstance(name, str) or not name or "." in name or name != name.strip():
        raise ValueError(
            f"register_loss: name must be a non-empty string without dots or surrounding spaces, "
            f"got {name!r}; pick a name like 'my_loss'."
        )

    def decorator(factory: _FactoryT) -> _FactoryT:
        if not callable(factory):
            raise ValueError(
                f"register_loss({name!r}): expected a class or function that returns an nn.Module, "
                f"got {type(factory).__name__}."
            )
        if name in _LOSS_FACTORIES:
            raise ValueError(
                f"register_loss: the loss name {name!r} is already registered (by "
                f"{_qualified_name(_LOSS_FACTORIES[name])}); choose another name."
            )
        _LOSS_FACTORIES[name] = factory
        return factory

    return decorator


def list_losses() -> list[str]:
    """Sorted names of all registered losses."""
    return sorted(_LOSS_FACTORIES)


def get_loss(name: str, **kwargs: object) -> nn.Module:
    """Build the loss registered as ``name`` with constructor keyword arguments ``kwargs``.

    Raises ``ValueError`` for an unknown name (listing the registered names) and for keyword
    arguments the loss does not accept (listing the ones it does).
    """
    if name not in _LOSS_FACTORIES:
        raise ValueError(
            f"Unknown loss name {name!r}. Registered losses: {', '.join(list_losses())}. "
            f"Register your own with @dmzoo.losses.register_loss('{name}')."
        )
    factory = _LOSS_FACTORIES[name]
    signature = inspect.signature(factory)
    try:
        signature.bind(**kwargs)
    except TypeError as error:
        variadic = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
        accepted = [p.name for p in signature.parameters.values() if p.kind not in variadic]
        raise ValueError(
            f"Loss {name!r} does not accept the arguments {sorted(kwargs)}: {error}. "
            f"Accepted keyword arguments: {accepted or 'none'}."
        ) from None
    module = factory(**kwargs)
    if not isinstance(module, nn.Module):
        raise ValueError(
            f"The factory registered as loss {name!r} returned {type(module).__name__}, "
            f"expected an nn.Module."
        )
    return module


def registered_name(module: nn.Module) -> str | None:
    """The registry name whose factory is ``type(module)``, or ``None`` if it was not registered."""
    for name, factory in _LOSS_FACTORIES.items():
        if factory is type(module):
            return name
    return None


def _qualified_name(factory: LossFactory) -> str:
    return f"{getattr(factory, '__module__', '?')}.{getattr(factory, '__qualname__', repr(factory))}"
