"""The thesis's CNR tables (Ch. 6) and their analogues in the simulator, side by side.

Each :class:`ThesisTable` holds one CNR table of the thesis as printed (method →
CNR per region), the family of the suite that simulates an analogous part, and for
each thesis region the ground-truth defect of ours that plays its role. The
comparison reports our CNRs beside the thesis's and whether the *ordering* of the
methods per region agrees — absolute CNRs depend on the noise model (thesis: real
sensors or Mitsuba rendering noise; ours: the simulated devices' noise model), the
orderings are what the thesis's conclusions rest on.

Design choice: the tables are data copied from the thesis text with their section
and table numbers, never recomputed; a method of the thesis that the station does
not have (the fusion strategies) stays in the table with no number of ours.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

__all__ = ["THESIS_TABLES", "ThesisTable", "compare", "order_agreement"]

#: Eq. 6.19 takes the *maximum* over the defect's region: on a raw bright-field image a
#: dark defect (absorber, bubble) has its maximum at background level, so the thesis's
#: bright-field CNRs of dark defects are near 0 by construction; our bright-field score
#: is the image's darkness against the free field, where a dark defect is the peak.
_BRIGHT_FIELD = (None, "thesis: Eq. 6.19's maximum on the raw bright-field image (a dark "
                       "defect's maximum is background); ours: the darkness score")


@dataclass(frozen=True)
class ThesisTable:
    key: str
    where: str  # section and sensor of the thesis
    part: str
    regions: tuple[str, ...]  # the thesis's column names
    cnr: dict[str, tuple[float, ...]]  # thesis method → CNR per region
    methods: dict[str, str]  # thesis method → our variant label ("" = none of ours)
    family: str  # our family (suite) that simulates the analogous part
    defects: tuple[str, ...]  # our ground-truth defect name per region
    parts: tuple[str, ...]  # our part (label) holding each region's defect
    note: str = ""
    #: Cells whose CNRs measure different quantities in the thesis and here: thesis
    #: method → (its regions, None = all; the reason). Their pairs are not counted.
    noncomparable: dict[str, tuple[tuple[int, ...] | None, str]] = field(default_factory=dict)


#: The headlamp cover of Sec. 6.1.3.2 and 6.2.1 (one table of Sec. 6.1.3.2 repeated in 6.2.1
#: beside the PSD) and the defects of our scene that play its regions.
_HEADLAMP: dict[str, Any] = {
    "part": "headlamp cover", "regions": ("1 (scattering)", "2 (absorbing)", "3 (absorbing)"),
    "family": "headlamp", "defects": ("impurity-1", "particle", "impurity-2"),
    "parts": ("headlamp-features",) * 3}
_HEADLAMP_CMD = (23.04, 31.11, 40.91)
_HEADLAMP_BRIGHT_FIELD = (4.29, 22.86, 4.29)


def _headlamp_noncomparable(*methods: str) -> dict[str, tuple[tuple[int, ...] | None, str]]:
    """Our headlamp scene has one absorber: the thesis's region 3 (an absorber) is played
    by a second bubble, so ``methods``' CNRs there measure another defect."""
    return {"Conventional bright field": _BRIGHT_FIELD,
            **{m: ((2,), "thesis region 3 is an absorber; ours a bubble") for m in methods}}


THESIS_TABLES: tuple[ThesisTable, ...] = (
    ThesisTable(
        key="6.1.3.1", where="Sec. 6.1.3.1, simulated 4f light-field camera 555×555, 9×9",
        part="biconvex lens", regions=("shape defect", "scattering inclusion"),
        cnr={"EMD": (6.64, 4.87), "CMD": (6.94, 6.67), "Telecentric camera": (136.33, 0.22)},
        methods={"EMD": "EMD", "CMD": "CMD", "Telecentric camera": "bright field"},
        noncomparable={"Telecentric camera": _BRIGHT_FIELD},
        family="lens", defects=("cut-front", "bubble-center"),
        parts=("lens-biconvex-shape", "lens-biconvex-bubble"),
        note="ours: laser deflection scanner sampling (one beam per sample), not the 4f camera"),
    ThesisTable(
        key="6.1.3.2-gob", where="Sec. 6.1.3.2, schlieren deflectometer 1210×1210, 9×9",
        part="glass gob", regions=("1 (absorbing)", "2", "3"),
        cnr={"EMD": (1.88, 7.65, 3.81), "CMD": (23.38, 15.07, 14.28),
             "Euclidean": (3.84, 5.09, 5.41), "Conventional bright field": (1.83, 1.05, 0.46)},
        methods={"EMD": "EMD", "CMD": "CMD", "Euclidean": "Euclidean",
                 "Conventional bright field": "bright field"},
        noncomparable={"Conventional bright field": _BRIGHT_FIELD},
        family="gob", defects=("particle-1", "bubble-1", "bubble-2"),
        parts=("gob-particles",) * 3,
        note="ours: scanner deflection maps of the gob (the schlieren method is listed apart)"),
    ThesisTable(
        key="6.1.3.2-headlamp", where="Sec. 6.1.3.2, laser deflection scanner 1397 px, 3×3",
        cnr={"EMD": (12.29, 30.73, 30.22), "CMD": _HEADLAMP_CMD,
             "Conventional bright field": _HEADLAMP_BRIGHT_FIELD},
        methods={"EMD": "EMD", "CMD": "CMD", "Conventional bright field": "bright field"},
        noncomparable=_headlamp_noncomparable("EMD", "CMD"), **_HEADLAMP,
        note="our scene has one absorber: region 3 is played by a second bubble"),
    ThesisTable(
        key="6.1.3.2-door", where="Sec. 6.1.3.2, laser deflection scanner, 3×3",
        part="washing-machine door glass", regions=("1 (scratch)", "2 (scattering)", "3 (shape)"),
        cnr={"EMD": (11.59, 26.90, 34.86), "CMD": (11.55, 41.77, 40.41),
             "Conventional bright field": (3.76, 3.09, 3.09)},
        methods={"EMD": "EMD", "CMD": "CMD", "Conventional bright field": "bright field"},
        noncomparable={"Conventional bright field": _BRIGHT_FIELD},
        family="door", defects=("scratch", "impurity-1", "shape-defect"),
        parts=("doorglass-scratch",) * 3),
    ThesisTable(
        key="6.2.1", where="Sec. 6.2.1, laser deflection scanner with PSD",
        cnr={"CMD": _HEADLAMP_CMD, "PSD": (17.92, 24.95, 10.19),
             "Conventional bright field": _HEADLAMP_BRIGHT_FIELD},
        methods={"CMD": "CMD", "PSD": "PSD", "Conventional bright field": "bright field"},
        noncomparable=_headlamp_noncomparable("CMD", "PSD"), **_HEADLAMP),
    ThesisTable(
        key="6.4.2", where="Sec. 6.4.2, simulated light transport, camera 100×100, display 500×500",
        part="biconvex lens, sub-pixel bubbles", regions=("r = 0.5", "r = 1.0", "r = 1.5"),
        cnr={"ScatterCount": (17.92, 42.37, 68.55), "ScatterWidth": (13.82, 16.55, 19.45),
             "Conventional bright field": (9.62, 25.77, 35.00)},
        methods={"ScatterCount": "ScatterCount", "ScatterWidth": "ScatterWidth",
                 "Conventional bright field": "bright field"},
        noncomparable={"Conventional bright field": _BRIGHT_FIELD},
        family="bubbles", defects=("r0.5-0", "r1-0", "r1.5-0"),
        parts=("bubbles-subpixel",) * 3),
    ThesisTable(
        key="6.3.4.1", where="Sec. 6.3.4.1, image fusion, test object 1",
        part="glass object 1", regions=("1", "2", "3"),
        cnr={"Bright field": (23.45, 10.12, 21.03),
             "All channel dark field": (68.24, 110.59, 120.59),
             "Noise-based selective fusion": (61.33, 96.89, 222.44),
             "SNR-based weighted fusion": (282.50, 215.00, 316.25)},
        methods={"Bright field": "bright field", "All channel dark field": "",
                 "Noise-based selective fusion": "", "SNR-based weighted fusion": ""},
        family="", defects=("", "", ""), parts=("", "", ""),
        note="the fusion methods have their own bench: see 'Image fusion, thesis 6.3.4 side "
             "by side' (station/evaluation/fusion.py), all three 6.3.4 tables"),
)


def order_agreement(ours: dict[str, float | None], theirs: dict[str, float],
                     skip: frozenset[str] = frozenset()) -> tuple[int, int]:
    """(agreeing, compared) method pairs: same sign of the CNR difference; pairs with a
    method in ``skip`` (non-comparable cells) are not counted."""
    agree = total = 0
    names = [m for m in theirs if ours.get(m) is not None and m not in skip]
    for a, b in combinations(names, 2):
        if theirs[a] == theirs[b]:
            continue
        total += 1
        agree += (theirs[a] > theirs[b]) == (ours[a] > ours[b])  # type: ignore[operator]
    return agree, total


def compare(accuracy: dict[str, Any]) -> list[dict[str, Any]]:
    """Each thesis table with our CNRs beside it and the agreement of the orderings.

    Each region reports ``pairs_agree`` / ``pairs`` over the comparable cells, the cells
    that are not (``noncomparable``: method → reason), and ``pairs_all_agree`` /
    ``pairs_all`` counted over every cell with a number (the count before cells were
    told apart).

    Parameters
    ----------
    accuracy : dict
        The result of :func:`station.evaluation.runner.run_accuracy`.
    """
    rows = {(r["family"], r["variant"]): r for r in accuracy.get("rows", [])}
    out = []
    for t in THESIS_TABLES:
        regions = []
        for i, region in enumerate(t.regions):
            theirs = {m: v[i] for m, v in t.cnr.items()}
            ours: dict[str, float | None] = {}
            for m, label in t.methods.items():
                row = rows.get((t.family, label)) if label else None
                ours[m] = _cnr_of(row, t.parts[i], t.defects[i]) if row else None
            nc = {m: why for m, (where, why) in t.noncomparable.items()
                  if where is None or i in where}
            agree, total = order_agreement(ours, theirs, frozenset(nc))
            agree_all, total_all = order_agreement(ours, theirs)
            best_theirs = max(theirs, key=lambda m: theirs[m])
            have = {m: v for m, v in ours.items() if v is not None}
            best_ours = max(have, key=lambda m: have[m]) if have else None
            regions.append({"region": region, "defect": t.defects[i], "thesis": theirs,
                            "ours": ours, "pairs_agree": agree, "pairs": total,
                            "pairs_all_agree": agree_all, "pairs_all": total_all,
                            "noncomparable": nc,
                            "best_thesis": best_theirs, "best_ours": best_ours})
        out.append({"key": t.key, "where": t.where, "part": t.part, "family": t.family,
                    "note": t.note, "regions": regions})
    return out


def _cnr_of(row: dict[str, Any], part: str, defect: str) -> float | None:
    for p in row.get("parts", []):
        if p["part"] == part:
            for d in p["defects"]:
                if d["name"] == defect:
                    return d["cnr"]
    return None
