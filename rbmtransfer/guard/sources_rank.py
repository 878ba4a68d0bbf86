"""The source ranking's records and rule (`rank_records`, host side) and its reasons in words."""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import numpy as np

from rbmtransfer.guard.settings import BY_TEACHING, CANDIDATES, REFUSED_BY_MAPPING, SOURCE_INFORMED
from rbmtransfer.guard.state import GuardDecision

__all__ = ["NONE", "SourceRanking", "SourceRecord", "rank_records", "source_words"]

# The choice where the guard refuses every source.
NONE = "none"


class SourceRecord(NamedTuple):
    """What the search and the guard say of one source (a pytree; a leading seed or source
    axis where stacked).

    Attributes:
        informative: [] bool, the search's verdict (its fit beats its null).
        ambiguous: [] bool, a rival correspondence scores within the search's margin.
        score: [] the chosen correspondence's dynamics error (lower is better).
        null_score: [] the same search's best error on `s'`-permuted rows.
        ratio: [] `score / null_score`.
        guard: the guard's `GuardDecision` on the source policy's transferred triplets.
    """
    informative: object
    ambiguous: object
    score: object
    null_score: object
    ratio: object
    guard: GuardDecision


class SourceRanking(NamedTuple):
    """`rank_sources`' answer (host values, one seed).

    Attributes:
        choice: the chosen source's name, or "none" (the guard refused every source).
        order: every source's name, best first.
        kept: name -> bool, the guard keeps a set built from the source's transfer.
        model_return: name -> the model return of the set the guard kept for it.
        records: name -> `SourceRecord` (NumPy leaves).
        reasons: name -> that source's verdict in words.
        reason: the ranking in words.
    """
    choice: str
    order: tuple
    kept: dict
    model_return: dict
    records: dict
    reasons: dict
    reason: str


def _kept(r: SourceRecord) -> bool:
    return (CANDIDATES[int(r.guard.choice)] in SOURCE_INFORMED
            and int(r.guard.rule) != REFUSED_BY_MAPPING)


def _kept_return(r: SourceRecord) -> float:
    return float(r.guard.model_returns[int(r.guard.choice)])


def _fit_words(r: SourceRecord, max_null_ratio: float) -> str:
    rule = f"score {float(r.score):.3g} / null {float(r.null_score):.3g} = {float(r.ratio):.2g}"
    if bool(r.informative):
        return f"the search's fit beats its null ({rule}, below {max_null_ratio:.2g})"
    return f"the search's fit is no better than its null ({rule}, not below {max_null_ratio:.2g})"


def source_words(name: str, r: SourceRecord, max_null_ratio: float) -> str:
    """One source's verdict in words: kept or refused, by which rule, with the model returns
    and the search's score against its null."""
    d = r.guard
    c = int(d.choice)
    rets = ", ".join(f"{CANDIDATES[i]} {float(d.model_returns[i]):.3g}"
                     for i in range(len(CANDIDATES)) if not math.isnan(float(d.model_returns[i])))
    fit = _fit_words(r, max_null_ratio)
    if _kept(r):
        how = "the teaching rule" if int(d.rule) == BY_TEACHING else "the model returns"
        return (f"{name}: kept: {fit}, and the guard kept its {CANDIDATES[c]} set by {how} "
                f"(model returns: {rets})")
    if int(d.rule) == REFUSED_BY_MAPPING:
        return (f"{name}: refused: {fit}, so the mapping transfers nothing from the source and "
                f"the guard used the {CANDIDATES[c]} set (model returns: {rets})")
    lacks = "it lacks an action" if not bool(d.holds_actions[0]) else "no terminal state, no spread"
    why = (f"the transferred set cannot teach ({lacks}) where another can"
           if int(d.rule) == BY_TEACHING else
           "in the fitted target model the transferred set's policy does worse")
    return (f"{name}: refused: {fit}, but the guard used the {CANDIDATES[c]} set: {why} "
            f"(model returns: {rets})")


def _order(records: dict, min_gain: float) -> tuple[list, list]:
    """(kept names best first, refused names best first): kept by model return, those
    within `min_gain` of the best by the search's ratio; refused informative first, by ratio."""
    ratio = {n: float(r.ratio) for n, r in records.items()}
    kept = [n for n, r in records.items() if _kept(r)]
    rets = {n: _kept_return(records[n]) for n in kept}
    ordered = []
    if kept:
        best = max(rets.values())
        tol = min_gain * max(abs(v) for v in rets.values()) + 1e-6
        tied = sorted((n for n in kept if rets[n] >= best - tol), key=ratio.get)
        ordered = tied + sorted((n for n in kept if n not in tied), key=lambda n: -rets[n])
    refused = sorted((n for n in records if n not in kept),
                     key=lambda n: (not bool(records[n].informative), ratio[n]))
    return ordered, refused


def _choice_words(kept: list, records: dict, min_gain: float) -> str:
    """Why the first kept source is first, against the other kept ones."""
    top = kept[0]
    if len(kept) == 1:
        return f"chose {top}: the only source whose transfer the guard keeps"
    r0, rest = records[top], kept[1:]
    rets = [_kept_return(records[n]) for n in kept]
    tol = min_gain * max(abs(v) for v in rets) + 1e-6
    others = ", ".join(f"{n} {_kept_return(records[n]):.3g}" for n in rest)
    nxt = records[rest[0]]
    if _kept_return(nxt) >= max(rets) - tol:  # both in the tie: the ratio ordered them
        return (f"chose {top}: {len(kept)} sources are kept and the model returns of their "
                f"kept sets tie within min_gain ({top} {_kept_return(r0):.3g}, {others}), so "
                f"the search's score against its null decides ({float(r0.ratio):.2g} against "
                f"{rest[0]}'s {float(nxt.ratio):.2g})")
    return (f"chose {top}: of the {len(kept)} sources the guard keeps, its kept set has the "
            f"highest model return in the shared target model ({_kept_return(r0):.3g}; "
            f"{others})")


def rank_records(records: dict, max_null_ratio: float = 0.5,
                 min_gain: float = 0.1) -> SourceRanking:
    """Ranks sources from their `SourceRecord`s (name -> one seed's record, in the order
    the user gave them), from target data only: kept sources first by the model return of
    the kept set, then the refused ones; the choice is the first kept one, else "none".

    `max_null_ratio` and `min_gain` are the search's and the guard's (for the words and the
    ties). All the records must come from one target model and one set of starts
    (`rank_sources`: one key, one target data set), or their model returns do not compare."""
    if not records:
        raise ValueError("records must hold at least one source's SourceRecord")
    records = {n: jax.tree.map(np.asarray, r) for n, r in records.items()}
    if any(np.ndim(r.guard.choice) for r in records.values()):
        raise ValueError("rank_records takes one seed's records (index the seed axis first)")
    kept, refused = _order(records, min_gain)
    reasons = {n: source_words(n, r, max_null_ratio) for n, r in records.items()}
    if kept:
        choice = kept[0]
        reason = _choice_words(kept, records, min_gain)
        if refused:
            reason += "; " + "; ".join(reasons[n] for n in refused)
    else:
        choice = NONE
        reason = ("none: the guard refuses every source's transfer, so learn from the target "
                  "data alone; " + "; ".join(reasons[n] for n in refused))
    return SourceRanking(choice=choice, order=tuple(kept + refused),
                         kept={n: _kept(r) for n, r in records.items()},
                         model_return={n: _kept_return(r) for n, r in records.items()},
                         records=records, reasons=reasons, reason=reason + ".")
