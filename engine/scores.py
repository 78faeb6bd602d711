"""How predicted labels compare with true ones: precision and recall per label, confusions."""

from __future__ import annotations

from collections import Counter


def precision_recall(truth: list[str], predicted: list[str]) -> dict:
    """Per true label ``{"precision", "recall", "queries"}``, and ``"_accuracy"`` over all.

    A label's precision is over the predictions of it (0 when nothing was predicted as it),
    its recall over its queries; a predicted label no query has (``unknown``, say) only
    lowers the others' recall.
    """
    if len(truth) != len(predicted):
        raise ValueError(f"{len(truth)} true labels but {len(predicted)} predicted")
    pairs = Counter(zip(truth, predicted, strict=True))
    n_true, n_pred = Counter(truth), Counter(predicted)
    out: dict = {}
    for c in sorted(n_true):
        tp = pairs[c, c]
        out[c] = {
            "precision": tp / n_pred[c] if n_pred[c] else 0.0,
            "recall": tp / n_true[c],
            "queries": n_true[c],
        }
    right = sum(n for (t, p), n in pairs.items() if t == p)
    out["_accuracy"] = right / len(truth) if truth else 0.0
    return out


def confusion(truth: list[str], predicted: list[str]) -> dict[str, dict[str, int]]:
    """``{true label: {predicted label: count}}``, labels sorted, the most frequent first."""
    pairs = Counter(zip(truth, predicted, strict=True))
    out: dict[str, dict[str, int]] = {}
    for (t, p), n in sorted(pairs.items(), key=lambda kv: (kv[0][0], -kv[1], kv[0][1])):
        out.setdefault(t, {})[p] = n
    return out
