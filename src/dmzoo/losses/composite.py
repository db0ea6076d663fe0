"""Weighted sums of registered losses, built from a config value.

A YAML config says ``loss: pairwise_log_l1`` (one term, weight 1.0) or
``loss: {pairwise_log_l1: 1.0, log_l1: 0.1}``; a term that needs arguments takes a mapping
with a ``weight`` and the loss's keyword arguments, e.g.
``loss: {berhu: {weight: 1.0, domain: log}}``. :func:`build_loss` turns any of these (or an
``nn.Module``) into a :class:`WeightedLoss`, whose forward returns the total and every
unweighted term, so each term can be logged on its own.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping

from torch import Tensor, nn

from .base import DepthLoss, OutputsLoss, Reduction, check_reduction
from .registry import get_loss, registered_name

__all__ = ["WeightedLoss", "build_loss", "ScaleInvariantLossWarning"]

LossSpec = str | Mapping[str, object] | nn.Module
"""What :func:`build_loss` accepts: a loss name, a mapping name -> weight, or a loss module."""


class ScaleInvariantLossWarning(UserWarning):
    """A loss made only of scale-invariant terms cannot fix the absolute depth scale."""


def _check_weight(name: str, weight: object) -> float:
    if isinstance(weight, bool) or not isinstance(weight, (int, float)):
        raise ValueError(
            f"Loss term {name!r}: weight must be a number, got {weight!r} "
            f"({type(weight).__name__}); write e.g. {{{name}: 1.0}}."
        )
    if not math.isfinite(weight) or weight < 0:
        raise ValueError(f"Loss term {name!r}: weight must be finite and >= 0, got {weight!r}.")
    return float(weight)


class WeightedLoss(nn.Module):
    """``total = sum_k weight_k * loss_k(log_pred, gt, mask)`` over named terms.

    ``terms`` maps a term name (a string without dots; it is the key in the logged terms) to
    ``(loss_module, weight)``; weights are finite and >= 0, at least one > 0 (a zero weight
    keeps a term for logging only). On construction it emits one
    :class:`ScaleInvariantLossWarning` when every positively weighted term is scale invariant.
    """

    def __init__(self, terms: Mapping[str, tuple[nn.Module, float]]) -> None:
        super().__init__()
        if not isinstance(terms, Mapping) or not terms:
            raise ValueError(
                f"WeightedLoss needs a non-empty mapping name -> (loss module, weight), got "
                f"{terms!r}."
            )
        losses: dict[str, nn.Module] = {}
        self.weights: dict[str, float] = {}
        for name, term in terms.items():
            if not isinstance(name, str) or not name or "." in name:
                raise ValueError(f"Loss term names must be non-empty strings without dots, got {name!r}.")
            if not (isinstance(term, tuple) and len(term) == 2 and isinstance(term[0], nn.Module)):
                raise ValueError(
                    f"Loss term {name!r}: expected a (loss module, weight) pair, got {term!r}."
                )
            losses[name] = term[0]
            self.weights[name] = _check_weight(name, term[1])
        if not any(weight > 0 for weight in self.weights.values()):
            raise ValueError(
                f"WeightedLoss: at least one weight must be > 0, got {self.weights}."
            )
        self.losses = nn.ModuleDict(losses)
        #: Whether a term needs the model's official outputs (:class:`~dmzoo.losses.base.OutputsLoss`).
        self.takes_outputs = any(getattr(loss, "takes_outputs", False) for loss in losses.values())
        active = [name for name, weight in self.weights.items() if weight > 0]
        self.scale_invariant = all(
            getattr(self.losses[name], "scale_invariant", False) for name in active
        )
        if self.scale_invariant:
            warnings.warn(
                f"The loss {self.weights} has only scale-invariant terms ({', '.join(active)}): "
                f"it ignores the global scale of the predicted depth, so absolute metrics such "
                f"as RMSE are not pinned. Fix: add a pointwise anchor term (e.g. "
                f"{{{active[0]}: 1.0, log_l1: 0.1}}), or use median alignment at inference "
                f"(dmzoo.losses.align_median_log_depth against the sensor depth).",
                ScaleInvariantLossWarning,
                stacklevel=2,
            )

    def forward(
        self, log_pred: Tensor, gt: Tensor, mask: Tensor | None = None,
        outputs: Mapping[str, Tensor] | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Return ``(total, terms)``: the weighted sum and each unweighted term (detached).

        ``outputs`` (a comparison model's official outputs, metres) feed the terms that take them.
        """
        weighted: list[Tensor] = []
        terms: dict[str, Tensor] = {}
        for name, loss in self.losses.items():
            if getattr(loss, "takes_outputs", False):
                if outputs is None:
                    raise ValueError(
                        f"Loss term {name!r} ({type(loss).__name__}) trains on a comparison model's "
                        f"official outputs, but none were given; use it with the model it belongs to "
                        f"(e.g. van_gansbeke2019 with gansbeke_mse), or pick a loss on log depth."
                    )
                value = loss(outputs, gt, mask)
            else:
                value = loss(log_pred, gt, mask)
            if not isinstance(value, Tensor) or value.ndim != 0:
                raise ValueError(
                    f"Loss term {name!r} ({type(loss).__name__}) must return a scalar tensor, "
                    f"got {value!r}."
                )
            terms[name] = value.detach()
            weighted.append(self.weights[name] * value)
        return sum(weighted[1:], weighted[0]), terms

    def extra_repr(self) -> str:
        return f"weights={self.weights}, scale_invariant={self.scale_invariant}"


def _term_from_spec(name: str, value: object) -> tuple[nn.Module, float]:
    if isinstance(value, Mapping):
        kwargs = dict(value)
        if "weight" not in kwargs:
            raise ValueError(
                f"Loss term {name!r}: a mapping value needs a 'weight' key (plus the loss's "
                f"arguments), got {value!r}; e.g. {{{name}: {{weight: 1.0}}}}."
            )
        weight = kwargs.pop("weight")
        non_string = [key for key in kwargs if not isinstance(key, str)]
        if non_string:
            raise ValueError(f"Loss term {name!r}: argument names must be strings, got {non_string}.")
        return get_loss(name, **kwargs), _check_weight(name, weight)
    return get_loss(name), _check_weight(name, value)


def build_loss(spec: LossSpec, reduction: Reduction | None = None) -> WeightedLoss:
    """Build a :class:`WeightedLoss` from a loss name, a mapping name -> weight, or a module.

    * ``"log_l2"``: that registered loss with weight 1.0;
    * ``{"pairwise_log_l1": 1.0, "log_l1": 0.1}``: a weighted sum; a value may also be a mapping
      ``{"weight": w, **loss_kwargs}``;
    * an ``nn.Module``: a :class:`WeightedLoss` is returned as is, any other loss module becomes
      one term of weight 1.0 named by its registry name (or its class name).

    ``reduction`` (``"image"`` or ``"pixels"``, see :func:`~dmzoo.losses.base.reduce_over_images`)
    is set on every :class:`~dmzoo.losses.base.DepthLoss` term; None leaves each term's own.
    An :class:`~dmzoo.losses.base.OutputsLoss` term keeps its official reduction. A term of
    another class reduces as it likes, so ``"pixels"`` is refused for it.
    """
    loss = _build_loss(spec)
    if reduction is not None:
        check_reduction(reduction)
        for name, term in loss.losses.items():
            if isinstance(term, DepthLoss):
                term.reduction = reduction
            elif isinstance(term, OutputsLoss):
                continue
            elif reduction != "image":
                raise ValueError(f"Loss term {name!r} ({type(term).__name__}) is not a dmzoo DepthLoss, so "
                                 f"reduction={reduction!r} cannot be applied to it; subclass "
                                 "dmzoo.losses.DepthLoss, or use reduction='image'.")
    return loss


def _build_loss(spec: LossSpec) -> WeightedLoss:
    if isinstance(spec, WeightedLoss):
        return spec
    if isinstance(spec, nn.Module):
        return WeightedLoss({registered_name(spec) or type(spec).__name__: (spec, 1.0)})
    if isinstance(spec, str):
        return WeightedLoss({spec: (get_loss(spec), 1.0)})
    if isinstance(spec, Mapping):
        if not spec:
            raise ValueError(
                "Loss spec is an empty mapping; give at least one term, e.g. {pairwise_log_l1: 1.0}."
            )
        terms = {}
        for name, value in spec.items():
            if not isinstance(name, str):
                raise ValueError(f"Loss spec keys must be loss names (strings), got {name!r}.")
            terms[name] = _term_from_spec(name, value)
        return WeightedLoss(terms)
    raise ValueError(
        f"Loss spec must be a loss name, a mapping name -> weight or an nn.Module, got "
        f"{type(spec).__name__} {spec!r}; e.g. 'pairwise_log_l1' or "
        f"{{'pairwise_log_l1': 1.0, 'log_l1': 0.1}}."
    )
