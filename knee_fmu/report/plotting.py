"""Shared figure styles: ligament bundle groups, per-bundle colours and line styles, panel helpers.

Bundles are grouped by ligament (seed Fig. 2): each group has a colour family and every bundle in it
its own shade and line style, so 18 bundles stay distinguishable on one axis or on one panel per group.
"""

from __future__ import annotations

from ..core.constants import LIGAMENT_NAMES

#: ligament groups, in panel order: (title, bundles)
BUNDLE_GROUPS = (
    ("ACL", ("aACL", "pACL")),
    ("PCL", ("aPCL", "pPCL")),
    ("MCL (superficial aMCL/iMCL/pCM, deep aCM/pMCL)", ("aMCL", "iMCL", "pCM", "aCM", "pMCL")),
    ("lateral (LCL, PFL)", ("LCL", "PFL")),
    ("posterior capsule", ("CAPa", "CAPl", "CAPo", "CAPm")),
    ("patellar tendon", ("PTm", "PTc", "PTl")),
)
#: one colour per group (tab10 hues) and the shades of it per bundle
_FAMILIES = {
    "ACL": ("#1f77b4", "#7fb8e6"),
    "PCL": ("#d62728", "#f28e8e"),
    "MCL": ("#2ca02c", "#98df8a", "#0b5d0b", "#5fbf5f", "#b5cf6b"),
    "lateral": ("#9467bd", "#c5b0d5"),
    "posterior capsule": ("#ff7f0e", "#8c4a0b", "#ffbb78", "#d4a017"),
    "patellar tendon": ("#555555", "#111111", "#999999"),
}
LINE_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)))
LEGEND_FONTSIZE = 8
#: colours of the two tibiofemoral compartments, the total and literature references (everywhere)
COMPARTMENT_COLORS = {"medial": "tab:blue", "lateral": "tab:orange", "total": "black"}
LITERATURE_COLOR = "gold"


def bundle_group(name: str) -> str:
    """Short group key ('ACL', 'PCL', 'MCL', 'lateral', 'posterior capsule', 'patellar tendon') of a bundle."""
    for title, names in BUNDLE_GROUPS:
        if name in names:
            return title.split(" (")[0]
    raise KeyError(f"bundle {name!r}: not one of {', '.join(LIGAMENT_NAMES)}")


def bundle_style(name: str) -> dict:
    """Matplotlib line keywords (color, ls, label) of one bundle: group colour family, own shade and style."""
    group = bundle_group(name)
    names = next(n for t, n in BUNDLE_GROUPS if t.split(" (")[0] == group)
    i = names.index(name)
    return {"color": _FAMILIES[group][i], "ls": LINE_STYLES[i % len(LINE_STYLES)], "label": name}


def grouped(names):
    """[(group title, [bundle names present in ``names``])] in panel order, empty groups dropped."""
    have = set(names)
    return [(title, [n for n in bundles if n in have]) for title, bundles in BUNDLE_GROUPS if have & set(bundles)]


def panel_grid(plt, n_panels, ncols=3, panel_size=(4.6, 3.2), sharex=True):
    """Figure with ``n_panels`` axes on a grid (extra axes removed); returns (fig, [axes])."""
    nrows = -(-n_panels // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_size[0] * ncols, panel_size[1] * nrows), sharex=sharex, squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[n_panels:]:
        fig.delaxes(ax)
    return fig, flat[:n_panels]


def save(fig, path, dpi=110):
    """Lay out, write and close a figure; returns the path."""
    import matplotlib.pyplot as plt

    if not fig.get_layout_engine():         # a figure laid out by its builder keeps that layout
        fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
