"""The data-driven decision tree (paper §4): ID3 over per-joint similarity of clip pairs.

Training examples are pairs of library clips. Attribute of joint j: *similar*
when its per-joint DTW distance D_j ≤ τ_j, else *different*; τ_j is learned
per joint as the cut of D_j that best separates same-label pairs from the
others (information gain). Class: the two clips share a label.

ID3 (Quinlan 1986, as the paper gives it): pick the attribute of largest
information gain, one branch per attribute value (multiway), recurse; stop
when (1) a branch has no example — a *different* leaf (the paper's value 0),
(2) all examples share a class — a leaf of that class, (3) no attribute is
left — a leaf of the majority class.

Nodes are plain dicts (stored as JSON in the library)::

    {"joint": "l_foot", "gain": 0.31, "n": 4000, "p_same": 0.5,
     "branches": {"similar": node, "different": node}}
    {"leaf": "same" | "different", "n": 120, "p_same": 0.93}
"""

from __future__ import annotations

import math

import numpy as np

from mocaprec.engine.skeleton import MODEL_JOINTS

VALUES = ("similar", "different")


def entropy(y: np.ndarray) -> float:
    """Entropy (bits) of boolean classes."""
    n = y.size
    if n == 0:
        return 0.0
    p = float(y.mean())
    return -sum(q * math.log2(q) for q in (p, 1.0 - p) if q > 0)


def gain(x: np.ndarray, y: np.ndarray) -> float:
    """Information gain of splitting classes ``y`` by attribute values ``x`` (paper §4.1)."""
    total = entropy(y)
    for v in np.unique(x):
        part = y[x == v]
        total -= part.size / y.size * entropy(part)
    return total


def learn_thresholds(distances: np.ndarray, same: np.ndarray, n_cuts: int = 64) -> np.ndarray:
    """τ per joint: the cut of D_j (among its quantiles) with the largest information gain.

    ``distances`` is ``(n_pairs, 16)`` (∞ allowed), ``same`` ``(n_pairs,)`` bool.
    """
    taus = np.zeros(distances.shape[1])
    for j in range(distances.shape[1]):
        d = distances[:, j]
        finite = d[np.isfinite(d)]
        if finite.size == 0:
            taus[j] = 0.0
            continue
        cuts = np.unique(np.quantile(finite, np.linspace(0, 1, n_cuts)))
        best, best_gain = cuts[0], -1.0
        for cut in cuts:
            g = gain(d <= cut, same)
            if g > best_gain:
                best, best_gain = cut, g
        taus[j] = float(best)
    return taus


def id3(
    x: np.ndarray,
    y: np.ndarray,
    attributes: list[int],
    max_depth: int | None = None,
    depth: int = 0,
) -> dict:
    """ID3 on attribute matrix ``x`` ``(n, n_attributes)`` (0 = similar, 1 = different) and classes ``y``."""
    n = int(y.size)
    if n == 0:
        return {"leaf": "different", "n": 0, "p_same": 0.0}  # rule (1): the paper's value 0
    p_same = float(y.mean())
    if p_same in (0.0, 1.0):
        return {
            "leaf": "same" if p_same == 1.0 else "different",
            "n": n,
            "p_same": p_same,
        }  # rule (2)
    if not attributes or (max_depth is not None and depth >= max_depth):
        return {
            "leaf": "same" if p_same > 0.5 else "different",
            "n": n,
            "p_same": p_same,
        }  # rule (3)
    gains = [gain(x[:, a], y) for a in attributes]
    k = int(np.argmax(gains))
    a = attributes[k]
    rest = [b for b in attributes if b != a]
    branches = {}
    for value, name in enumerate(VALUES):
        mask = x[:, a] == value
        branches[name] = id3(x[mask], y[mask], rest, max_depth, depth + 1)
    return {
        "joint": MODEL_JOINTS[a],
        "gain": float(gains[k]),
        "n": n,
        "p_same": p_same,
        "branches": branches,
    }


def check_tree(node, where: str = "tree") -> None:
    """``ValueError`` naming the first node that is neither a leaf ("same" or "different")
    nor a test of a model joint with a similar and a different branch (a library's stored
    tree is read back with it)."""
    if not isinstance(node, dict):
        raise ValueError(f"{where} is a {type(node).__name__}, not a node")
    if "leaf" in node:
        if node["leaf"] not in ("same", "different"):
            raise ValueError(f"{where}: leaf {node['leaf']!r} is neither 'same' nor 'different'")
        return
    if node.get("joint") not in MODEL_JOINTS:
        raise ValueError(f"{where}: {node.get('joint')!r} is not a model joint")
    branches = node.get("branches")
    if not isinstance(branches, dict) or set(branches) != set(VALUES):
        raise ValueError(f"{where}: a test needs the branches {' and '.join(VALUES)}")
    for value in VALUES:
        check_tree(branches[value], f"{where} → {node['joint']} {value}")


def leaf_values(tree: dict) -> set[str]:
    if "leaf" in tree:
        return {tree["leaf"]}
    return set().union(*(leaf_values(c) for c in tree["branches"].values()))


def simplify(tree: dict) -> dict:
    """The same decisions with fewer tests: a subtree whose leaves all say the same becomes
    one leaf. ID3 grows such subtrees (a split can gain information without changing any
    decision); in a cascade each of their nodes is a DTW computed for nothing."""
    if "leaf" in tree:
        return tree
    values = leaf_values(tree)
    if len(values) == 1:
        return {"leaf": values.pop(), "n": tree["n"], "p_same": tree["p_same"]}
    return {**tree, "branches": {k: simplify(v) for k, v in tree["branches"].items()}}


def classify(tree: dict, similar: dict[str, bool]) -> bool:
    """Follow the tree with per-joint similarity; True for a 'same' leaf."""
    node = tree
    while "leaf" not in node:
        node = node["branches"]["similar" if similar[node["joint"]] else "different"]
    return node["leaf"] == "same"


def joint_weights(tree: dict) -> np.ndarray:
    """Weight per model joint: Σ over its nodes of (share of training pairs reaching it) · gain, sum 1."""
    w = np.zeros(len(MODEL_JOINTS))
    total = max(tree.get("n", 1), 1)

    def walk(node: dict) -> None:
        if "leaf" in node:
            return
        w[MODEL_JOINTS.index(node["joint"])] += node["n"] / total * node["gain"]
        for child in node["branches"].values():
            walk(child)

    walk(tree)
    if w.sum() <= 0:
        return np.full(len(MODEL_JOINTS), 1.0 / len(MODEL_JOINTS))
    return w / w.sum()


def depth_order(tree: dict) -> list[str]:
    """Joints by the shallowest level they appear at (ties by gain): the query order."""
    seen: dict[str, tuple[int, float]] = {}

    def walk(node: dict, depth: int) -> None:
        if "leaf" in node:
            return
        j = node["joint"]
        if j not in seen or (depth, -node["gain"]) < seen[j]:
            seen[j] = (depth, -node["gain"])
        for child in node["branches"].values():
            walk(child, depth + 1)

    walk(tree, 0)
    return sorted(seen, key=lambda j: seen[j])


def format_tree(tree: dict, indent: str = "") -> str:
    """The tree as indented text: one line per node."""
    if "leaf" in tree:
        return f"{indent}→ {tree['leaf']} (n={tree['n']}, p_same={tree['p_same']:.2f})"
    lines = [f"{indent}{tree['joint']}  gain {tree['gain']:.3f}  n={tree['n']}"]
    for value in VALUES:
        child = tree["branches"][value]
        lines.append(f"{indent}  {value}:")
        lines.append(format_tree(child, indent + "    "))
    return "\n".join(lines)


def tree_size(tree: dict) -> tuple[int, int]:
    """(internal nodes, depth)."""
    if "leaf" in tree:
        return 0, 0
    sizes = [tree_size(c) for c in tree["branches"].values()]
    return 1 + sum(s for s, _ in sizes), 1 + max(d for _, d in sizes)
