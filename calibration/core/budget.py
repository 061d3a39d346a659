"""Epoch budgets: how many epochs a cell trains for under a study profile.

A profile trains each model for its own epochs (``model.train.<regime>.epochs``) unless

- ``profile.max_epochs`` is set (the quick smoke test: every cell the same few epochs), or
- a rule of ``profile.epoch_scale`` matches the cell: the first rule whose keys (any of
  ``arch``, ``loss``, ``split``, ``dataset``) all equal the cell's trains it for
  ``max(1, round(scale × epochs))`` epochs. Such a cell is *on a budget*: its run carries the
  tag ``epoch_budget`` (e.g. ``60/600``) and the report flags it in every table.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

RULE_KEYS = ("arch", "loss", "split", "dataset")
FULL = "full"


def scale_rule(rules: Sequence[Mapping] | None, cell: Mapping[str, str]) -> Mapping | None:
    """The first rule of ``rules`` matching ``cell`` (arch / loss / split / dataset), or None."""
    for rule in rules or ():
        if all(str(rule[k]) == str(cell[k]) for k in RULE_KEYS if k in rule):
            return rule
    return None


def check_rules(rules: Sequence[Mapping] | None) -> list[str]:
    """One line per malformed ``profile.epoch_scale`` rule (unknown key, scale missing or ≤ 0)."""
    errors = []
    for i, rule in enumerate(rules or ()):
        key = f"profile.epoch_scale[{i}]"
        unknown = sorted(set(rule) - {*RULE_KEYS, "scale"})
        if unknown:
            errors.append(f"{key} has unknown keys {unknown}; a rule matches on {list(RULE_KEYS)}.")
        scale = rule.get("scale")
        if not isinstance(scale, int | float) or isinstance(scale, bool) or not scale > 0:
            errors.append(f"{key}.scale={scale!r} must be a number > 0 (1 = the full epochs).")
    return errors


def training_epochs(
    model_epochs: int,
    max_epochs: int | None,
    rules: Sequence[Mapping] | None,
    cell: Mapping[str, str],
) -> tuple[int, str]:
    """(epochs to train, the ``epoch_budget`` tag: ``full`` or ``<epochs>/<model_epochs>``)."""
    if max_epochs:
        return int(
            max_epochs
        ), FULL if max_epochs >= model_epochs else f"{max_epochs}/{model_epochs}"
    rule = scale_rule(rules, cell)
    if rule is None or rule["scale"] >= 1:
        return int(model_epochs), FULL
    epochs = max(1, round(rule["scale"] * model_epochs))
    return epochs, f"{epochs}/{model_epochs}"
