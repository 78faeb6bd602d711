"""Pictures written as files a user can open (matplotlib, the ``plot`` extra)."""

from __future__ import annotations

from pathlib import Path

from mocaprec.engine.clip import ClipFeatures
from mocaprec.engine.errors import MocapError
from mocaprec.engine.features import code_letters
from mocaprec.engine.skeleton import MODEL_JOINTS


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise ImportError("plots need matplotlib: pip install 'mocaprec[plot]'") from exc
    return plt


def _save(plt, fig, out: str | Path, dpi: int) -> Path:
    """Write the figure; an unwritable place is one clear error, the figure closed either way."""
    try:
        fig.savefig(out, dpi=dpi)
    except OSError as exc:
        raise MocapError(f"{out}: cannot write the picture: {exc.strerror or exc}") from exc
    finally:
        plt.close(fig)
    return Path(out)


def plot_keyspaces(clip: ClipFeatures, out: str | Path) -> Path:
    """Keyspace timeline: one row per model joint, one bar per keyspace coloured by its code.

    Thin black ticks above a row mark space noise (absorbed runs).
    """
    plt = _pyplot()

    fps = clip.body.fps
    cmap = plt.get_cmap("tab20")
    fig, ax = plt.subplots(figsize=(12, 6.5), layout="constrained")
    for row, model in enumerate(MODEL_JOINTS):
        y = len(MODEL_JOINTS) - 1 - row
        ks = clip.keyspaces[model]
        for code, start, length in ks.absorbed:
            ax.broken_barh([(start / fps, length / fps)], (y - 0.4, 0.8), color=cmap(int(code)))
            if length / fps > 0.25:
                ax.text(
                    (start + length / 2) / fps,
                    y,
                    code_letters(int(code)),
                    ha="center",
                    va="center",
                    fontsize=6,
                )
        for _, start, length in ks.noise:
            ax.plot(
                [start / fps, (start + length) / fps], [y + 0.45, y + 0.45], color="black", lw=1
            )
    ax.set_yticks(range(len(MODEL_JOINTS)), list(reversed(MODEL_JOINTS)))
    ax.set_xlabel("seconds")
    ax.set_xlim(0, max(clip.motion.n_frames / fps, 1e-3))
    ax.set_title(
        f"{Path(clip.motion.source).name}: keyspaces per joint "
        "(F front, L left, H high, X far; black: space noise)"
    )
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(c)) for c in range(16)]
    fig.legend(
        handles,
        [f"{c:2d} {code_letters(c)}" for c in range(16)],
        loc="outside right",
        fontsize=7,
        title="code",
    )
    out = Path(out)
    return _save(plt, fig, out, 110)


def plot_tree(tree: dict, out: str | Path) -> Path:
    """The learned decision tree: joints at the nodes, similar/different on the edges."""
    plt = _pyplot()
    positions: dict[int, tuple[float, float]] = {}
    labels: dict[int, str] = {}
    edges: list[tuple[int, int, str]] = []
    leaves = [0]

    def place(node: dict, depth: int) -> int:
        key = len(positions)
        positions[key] = (0.0, -depth)
        if "leaf" in node:
            positions[key] = (float(leaves[0]), -depth)
            leaves[0] += 1
            labels[key] = f"{node['leaf']}\nn={node['n']}"
            return key
        kids = [(v, place(node["branches"][v], depth + 1)) for v in ("similar", "different")]
        xs = [positions[k][0] for _, k in kids]
        positions[key] = (sum(xs) / len(xs), -depth)
        labels[key] = f"{node['joint']}\ngain {node['gain']:.2f}"
        edges.extend((key, k, v) for v, k in kids)
        return key

    place(tree, 0)
    width = max(6.0, 1.1 * leaves[0])
    depth = 1 - min(y for _, y in positions.values())
    fig, ax = plt.subplots(figsize=(min(width, 40), 1.4 * depth + 1), layout="constrained")
    for a, b, v in edges:
        (xa, ya), (xb, yb) = positions[a], positions[b]
        ax.plot([xa, xb], [ya, yb], color="tab:green" if v == "similar" else "tab:red", lw=1)
        ax.text((xa + xb) / 2, (ya + yb) / 2, "sim" if v == "similar" else "diff", fontsize=6)
    for k, (x, y) in positions.items():
        leaf = labels[k].startswith(("same", "different"))
        color = ("#cdeccd" if labels[k].startswith("same") else "#f4cccc") if leaf else "#dde6f7"
        ax.text(x, y, labels[k], ha="center", va="center", fontsize=7,
                bbox={"boxstyle": "round", "fc": color, "ec": "grey"})  # fmt: skip
    ax.set_axis_off()
    ax.set_title("learned decision tree (paper §4): joints tested in order, green = similar")
    out = Path(out)
    return _save(plt, fig, out, 100)


def plot_learning_curve(rows: list[dict], out: str | Path) -> Path:
    """Accuracy on held-apart pairs against training-set size (paper fig. 4)."""
    plt = _pyplot()
    x = [r["train_pairs"] for r in rows]
    y = [r["accuracy"] for r in rows]
    e = [r["std"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    ax.errorbar(x, y, yerr=e, marker="o", capsize=3)
    ax.set_xscale("log")
    ax.set_xlabel("training pairs")
    ax.set_ylabel("accuracy on held-apart pairs")
    ax.set_title("decision tree learning curve (paper fig. 4)")
    ax.grid(alpha=0.3)
    out = Path(out)
    return _save(plt, fig, out, 110)


def plot_precision_recall(report: dict, out: str | Path) -> Path:
    """Per content precision and recall of each direction of ``benchmarks/eval_retrieval.py``:
    the cascade's label, its nearest clips' vote alone, and ``all``'s label."""
    plt = _pyplot()
    keys = [k for k in ("A->B", "B->A") if k in report]
    fig, axes = plt.subplots(
        2, len(keys), figsize=(6.5 * len(keys), 7), layout="constrained", squeeze=False
    )
    series = (
        ("cascade", lambda d: d["table3"]["cascade"]),
        ("cascade, vote alone", lambda d: d["cascade_knn_only"]),
        ("all", lambda d: d["table3"]["all"]),
    )
    for col, key in enumerate(keys):
        d = report[key]
        contents = [c for c in d["table3"]["cascade"] if not c.startswith("_")]
        for row, what in enumerate(("precision", "recall")):
            ax = axes[row][col]
            width = 0.8 / len(series)
            for k, (name, table) in enumerate(series):
                values = [table(d).get(c, {}).get(what, 0.0) for c in contents]
                ax.bar(
                    [i + (k - 1) * width for i in range(len(contents))], values, width, label=name
                )
            ax.axhline(0.95, color="k", lw=0.8, ls="--")
            ax.set_ylim(0, 1.05)
            ax.set_xticks(range(len(contents)), contents, rotation=40, ha="right", fontsize=8)
            ax.set_ylabel(what)
            lib, qs = d["library"], d["queries"]
            ax.set_title(f"library {lib['group']} ({lib['clips']} clips) → queries {qs['group']}")
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside upper center", ncols=len(series), fontsize=9)
    out = Path(out)
    return _save(plt, fig, out, 110)


def plot_query_times(report: dict, out: str | Path) -> Path:
    """Table 2 of ``benchmarks/eval_retrieval.py`` drawn: median ms per query against the
    query window's length, per library size, for ``all``, ``exact``, the cascade and the
    cascade's walk of the tree alone, with all / cascade written at each cascade point."""
    plt = _pyplot()
    rows = report["table2"]
    sizes = sorted({int(k.split()[0].split("=")[1]) for k in rows})
    fig, axes = plt.subplots(
        1, len(sizes), figsize=(5.5 * len(sizes), 4.2), layout="constrained", squeeze=False
    )
    for ax, n in zip(axes[0], sizes, strict=True):
        keys = sorted((k for k in rows if k.startswith(f"N={n} ")),
                      key=lambda k: int(k.split("(")[1].rstrip(")")))  # fmt: skip
        frames = [int(k.split("(")[1].rstrip(")")) for k in keys]
        for mode, style in (("all", "s-"), ("exact", "^-"), ("cascade", "o-")):
            ax.plot(frames, [rows[k][mode]["ms"] for k in keys], style, label=mode)
        ax.plot(frames, [rows[k]["cascade"]["walk_ms"] for k in keys], "o--", color="0.5",
                label="cascade, walk of the tree alone")  # fmt: skip
        for f, k in zip(frames, keys, strict=True):
            ax.annotate(f"{rows[k]['all_over_cascade']:.1f}x", (f, rows[k]["cascade"]["ms"]),
                        textcoords="offset points", xytext=(0, -14), ha="center", fontsize=8)  # fmt: skip
        ax.set_yscale("log")
        plain = plt.FuncFormatter(lambda v, _: f"{v:g}")
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(plain)
        ax.tick_params(axis="y", which="minor", labelsize=7)
        ax.set_xticks(frames)
        ax.set_xlabel("query window, frames (30 fps)")
        count = rows[keys[0]].get("queries")  # older reports do not say
        ax.set_ylabel("median ms per query" + (f", {count} queries" if count else ""))
        ax.set_title(f"library of N = {n} clips (under the cascade: all / cascade)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=8)
    out = Path(out)
    return _save(plt, fig, out, 110)


def plot_timeline(
    rows: list[tuple[str, list[tuple[float, str, float]]]], seconds: float, title: str,
    out: str | Path,
) -> Path:  # fmt: skip
    """Labels over time, a row each (top first): ``(name, [(s, label, confidence), ...])``,
    each label holding from its time to the next one's (``seconds``: where the last ends);
    paler where less confident."""
    plt = _pyplot()
    names = sorted({lab for _, spans in rows for _, lab, _ in spans})
    cmap = plt.get_cmap(
        "tab10" if len(names) <= 10 else "tab20"
    )  # tab20's pale halves read as unsure
    color = {lab: cmap(k % cmap.N) for k, lab in enumerate(names)}
    fig, ax = plt.subplots(figsize=(12, 1.2 + 0.7 * len(rows)), layout="constrained")
    for row, (_, spans) in enumerate(rows):
        y = len(rows) - 1 - row
        for k, (t, lab, conf) in enumerate(spans):
            until = spans[k + 1][0] if k + 1 < len(spans) else seconds
            ax.broken_barh([(t, max(until - t, 1e-3))], (y - 0.4, 0.8), color=color[lab],
                           alpha=0.35 + 0.65 * min(max(conf, 0.0), 1.0))  # fmt: skip
    ax.set_yticks(range(len(rows)), [name for name, _ in reversed(rows)])
    ax.set_xlim(0, max(seconds, 1e-3))
    ax.set_xlabel("seconds")
    ax.set_title(f"{title} (paler: less confident)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=color[lab]) for lab in names]
    fig.legend(handles, names, loc="outside right", fontsize=7)
    out = Path(out)
    return _save(plt, fig, out, 110)


def plot_windows(docs: list[dict], rules: list[tuple[float, str, float]], seconds: float,
                 out: str | Path) -> Path:  # fmt: skip
    """What was said when over one file: the semantic rules' label changes (``rules``:
    ``(s, label, confidence)``, :func:`mocaprec.engine.semantics.label_timeline`) and each window's
    label (:func:`mocaprec.engine.evaluation.query_documents`) from its end to the next window's,
    as the live service publishes them. ``seconds``: the file's length."""
    windows = [(d["window"][1], d["label"], d["confidence"]) for d in docs]
    title = f"{docs[0]['query']}: labels over time ({docs[0]['mode']})"
    return plot_timeline([("rules", rules), ("library\n(windows)", windows)], seconds, title, out)


def plot_eval(doc: dict, out: str | Path) -> Path:
    """``mocaprec eval`` drawn: precision and recall per label (the label and the vote alone)
    beside the confusions (true label down, what was said across; each row's share)."""
    plt = _pyplot()
    labels = list(doc["labels"])
    said = sorted({p for row in doc["confusion"].values() for p in row} | set(labels))
    fig, (left, right) = plt.subplots(
        1, 2, figsize=(13, 0.35 * max(len(labels), 6) + 2.5), layout="constrained"
    )
    y = range(len(labels))
    for k, (name, key, what) in enumerate((
        ("precision", "labels", "precision"), ("recall", "labels", "recall"),
        ("vote alone: precision", "vote", "precision"), ("vote alone: recall", "vote", "recall"),
    )):  # fmt: skip
        left.barh([i + (k - 1.5) * 0.2 for i in y], [doc[key][lab][what] for lab in labels], 0.2,
                  label=name, alpha=1.0 if key == "labels" else 0.45)  # fmt: skip
    left.set_yticks(list(y), labels)
    left.invert_yaxis()
    left.set_xlim(0, 1.05)
    left.set_xlabel("share")
    fig.legend(*left.get_legend_handles_labels(), loc="outside lower left", ncols=4, fontsize=8)
    left.set_title(f"{doc['queries']} queries, accuracy {doc['accuracy']:.2f}")
    grid = [[doc["confusion"].get(t, {}).get(p, 0) for p in said] for t in labels]
    shares = [[n / max(sum(row), 1) for n in row] for row in grid]
    right.imshow(shares or [[0.0]], cmap="Blues", vmin=0, vmax=1, aspect="auto")
    for i, row in enumerate(grid):
        for j, n in enumerate(row):
            if n:
                right.text(j, i, str(n), ha="center", va="center", fontsize=7,
                           color="white" if shares[i][j] > 0.6 else "black")  # fmt: skip
    right.set_xticks(range(len(said)), said, rotation=40, ha="right", fontsize=8)
    right.set_yticks(list(y), labels, fontsize=8)
    right.set_xlabel("said")
    right.set_ylabel("true label")
    right.set_title("confusions (counts; colour: share of the row)")
    fig.suptitle(f"{Path(doc['library']).name}: {doc['mode']}, top {doc['top']}")
    out = Path(out)
    return _save(plt, fig, out, 110)
