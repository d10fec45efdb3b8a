"""Teaching the registered variation model: the good parts' scores in the first good part's
frame (:class:`TeachLot`); see :mod:`station.inspection.registration` for the model.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pipeline.register import (
    Outline,
    Pose,
    describe_outline,
    move_image,
    outline_residual,
    refine_shift,
)
from pipeline.robust import highpass_sigma
from station.inspection import error_rate, lens, modes
from station.inspection.outline import (
    judged_samples,
    outline_pose,
    registrable,
    structure_match,
    subsample_registered,
)

__all__ = ["TeachLot"]


class TeachLot:
    """Per-pixel mean, σ and maximum of good parts' scores in the reference frame.

    Feed every good part's :class:`~station.inspection.methods.base.Processed` to :meth:`add`, then
    take :meth:`taught`. Without a usable outline (none found, a given outline, or one
    reaching the field's border) the scores are accumulated where they lie, unmoved, and
    no registration model is stored.
    """

    def __init__(self, recipe: Any) -> None:
        self.recipe = recipe
        self.registrable = registrable(recipe)  # the recipe registers by the outline
        self.register = self.registrable  # ... and this lot still can
        # the scores move into the reference frame to a fraction of a sample
        self.subsample = self.registrable and subsample_registered(recipe)
        self.support: np.ndarray | None = None
        self.reference: Outline | None = None
        self.reference_mask: np.ndarray | None = None
        self.reference_image: np.ndarray | None = None  # the reference part's score
        self.poses: list[Pose] = []
        self.outlines: list[Outline] = []
        self.masks: list[np.ndarray] = []
        self.structure: list[float] = []
        self._cut: list[bool] = []  # each part's contact with the field's border
        self.n = 0
        self._mean: np.ndarray | None = None
        self._m2: np.ndarray | None = None
        self._max: np.ndarray | None = None
        # Each good part's score and judged samples (reference frame), for the taught
        # noise level (the residual's high-pass spread, see ``taught``).
        self._residual_parts: list[tuple[np.ndarray, np.ndarray]] = []
        self.optics: list[np.ndarray] = []  # each good part's focal length and decentration
        self._samples: list[int] = []  # each good part's samples (as the teach report counts)

    def add(self, processed: Any) -> Pose | None:
        """Accumulate one good part; returns its pose (None when not registered)."""
        if getattr(self.recipe, "optics", None) is not None and hasattr(processed, "beams"):
            fit = lens.measure(processed, self.recipe)
            if fit is not None:
                self.optics.append(lens.teach_values(fit))
        score = np.asarray(processed.score, np.float64)
        mask = np.asarray(processed.mask, bool)
        self._samples.append(int(np.count_nonzero(mask)))
        pose = getattr(processed, "pose", None)  # a method that registers itself
        outline = None  # the part's outline, where the recipe registers by it
        if pose is None and self.registrable and mask.any():
            outline = None if mask.all() else describe_outline(mask)
            self._check_lot(outline is None or outline.touches_border)
        if pose is None and self.register:
            if outline is None:
                self.register = False
            else:
                if outline.touches_border:
                    # The taught parts must lie wholly in the field: the reference outline
                    # and the lot's spread are measured on whole outlines.
                    self.register = False
                else:
                    if self.reference is None:
                        self.reference, self.reference_mask = outline, mask.copy()
                        self.reference_image = score.astype(np.float32)
                    assert self.reference_mask is not None
                    pose = outline_pose(self.reference, self.reference_mask, outline,
                                         mask, self.recipe)
                    if self.subsample and self.reference_image is not None:
                        pose, _ = refine_shift(self.reference_image, score, pose, mask)
                    self.outlines.append(outline)
                    self.masks.append(mask.copy())
                    self.poses.append(pose)
        judged = mask  # where this part is judged, in the reference frame
        if self.register and pose is not None and hasattr(processed, "x_mm"):
            # in its own frame, drawn once: the structure match and the support need it
            here = judged_samples(processed, self.recipe, pose)
            if self._mean is not None and self._max is not None \
                    and score.shape == self._mean.shape:
                self._add_structure(processed, pose, here)
            judged = self._add_support(here, pose)
        elif pose is not None:
            judged = move_image(mask.astype(np.float32), pose, to_reference=True) > 0.5
        if pose is not None:
            by_outline = outline is not None and self.register
            score = move_image(score, pose, to_reference=True,
                               subsample=self.subsample and by_outline).astype(np.float64)
        if self._mean is None or self._m2 is None or self._max is None:
            self._mean, self._m2 = np.zeros_like(score), np.zeros_like(score)
            self._max = np.full_like(score, -np.inf)
        elif score.shape != self._mean.shape:
            raise ValueError(f"good part {self.n + 1} gave a {score.shape} image, earlier ones "
                             f"{self._mean.shape}")
        mean, m2 = self._mean, self._m2
        self.n += 1
        delta = score - mean  # Welford: a numerically stable running variance
        mean += delta / self.n
        m2 += delta * (score - mean)
        np.maximum(self._max, score, out=self._max)
        self._residual_parts.append((score.astype(np.float32), judged))
        return pose

    def _check_lot(self, cut: bool) -> None:
        """A lot some of whose parts the field cuts and some not cannot be taught: record
        this part's contact with the field's border (``cut``), raise on a mix.

        A part larger than the field is cut in every teach part (no registration: its
        outline is the field's). A lot whose parts are whole but one is cut was placed
        badly or has parts the field does not hold: its model would silently lose the
        registration (the reference must be whole), so the teach stops and says which.

        Raises
        ------
        ValueError
            This part's contact differs from the parts taught before it.
        """
        self._cut.append(cut)
        if all(self._cut) or not any(self._cut):
            return
        cut_parts = [i + 1 for i, c in enumerate(self._cut) if c]
        whole = [i + 1 for i, c in enumerate(self._cut) if not c]
        raise ValueError(
            f"good part {len(self._cut)}: the scan field's border cuts good part(s) "
            f"{', '.join(map(str, cut_parts))} of the teach lot but not part(s) "
            f"{', '.join(map(str, whole))}; the registered variation model is taught on "
            "parts that all lie wholly inside the field — place good part(s) "
            f"{', '.join(map(str, cut_parts))} again, or enlarge the recipe's field "
            "(acquisition field_mm) to hold the lot's placement and size scatter")

    def _add_structure(self, processed: Any, pose: Pose, judged: np.ndarray) -> None:
        """This part's match against the parts taught before it (in its own frame, over
        ``judged``, where it is judged)."""
        assert self._mean is not None and self._max is not None
        value = structure_match(processed.score, move_image(self._mean, pose),
                                move_image(self._max, pose), judged)
        if value is not None:
            self.structure.append(value)

    def _add_support(self, judged: np.ndarray, pose: Pose) -> np.ndarray:
        """Narrow the taught support to where this good part was judged (``judged``, its
        own frame); returns those samples in the reference frame."""
        judged = move_image(judged.astype(np.float32), pose, to_reference=True) > 0.5
        self.support = judged if self.support is None else self.support & judged
        return judged

    def taught(self) -> dict[str, np.ndarray]:
        """``score_mean``, ``score_std``, ``score_max``, ``score_count`` and, when the lot
        was registered, the reference outline and the lot's spread (``reg_*``)."""
        if self.n < 2 or self._mean is None or self._m2 is None or self._max is None:
            raise ValueError(f"a variation model needs at least 2 good parts, got {self.n}")
        out = {"score_mean": self._mean.astype(np.float32),
               "score_std": np.sqrt(self._m2 / (self.n - 1)).astype(np.float32),
               "score_max": self._max.astype(np.float32),
               "score_count": np.asarray(self.n)}
        if self.optics:
            out["optics_lot"] = np.stack(self.optics)
        limit = self._mode_limit()
        if limit > 0:
            # what the lot's own placement does to the score (station.inspection.modes)
            out.update(modes.teach_modes([s for s, _ in self._residual_parts],
                                         [j for _, j in self._residual_parts],
                                         self._mean, out["score_std"], max_modes=limit))
        self._guard_rate(out)
        noise = self._noise_level()
        if math.isfinite(noise) and noise > 0:
            out["score_noise"] = np.asarray(noise, np.float64)
        if (self.register and self.reference is not None and self.reference_mask is not None
                and len(self.outlines) == self.n):
            residuals = [outline_residual(self.reference_mask, m, p)
                         for m, p in zip(self.masks, self.poses, strict=True)]
            out.update(
                reg_outline=self.reference.to_array(),
                reg_mask=self.reference_mask.astype(np.uint8),
                reg_lot=np.array([[o.diameter_px, o.area_px, r, *p.scale]
                                  for o, r, p in zip(self.outlines, residuals, self.poses,
                                                     strict=True)], np.float64),
            )
            if self.subsample and self.reference_image is not None:
                out["reg_subsample"] = np.asarray(1, np.uint8)
                out["reg_image"] = self.reference_image
            if self.structure:
                out["reg_structure"] = np.array(self.structure, np.float64)
            if self.support is not None:
                out["reg_support"] = self.support.astype(np.uint8)
        return out

    def _guard_rate(self, out: dict[str, np.ndarray]) -> None:
        """A recipe stating a false-reject rate: no good part of the lot itself, held out
        (judged against the other parts' mean, or mean and modes), may exceed the limit —
        each sample's σ is raised to at least its largest held-out residual over the
        rate's multiplier. The rate assumes Gaussian residuals; a sample whose good parts
        differ by a flicker (a bin-crossing line that some parts show and others not, an
        edge that a sub-sample placement moves across a sample) has heavier tails, and the
        lot shows it. Elsewhere the largest of ``n`` Gaussian residuals lies far inside the
        multiplier, so nothing changes there. ``score_held_out_max`` is consumed."""
        worst = out.pop("score_held_out_max", None)
        spec = getattr(self.recipe, "threshold", None)
        rate = getattr(spec, "false_reject_rate", None)
        if rate is None or self.n < 3 or self._mean is None or not self._residual_parts:
            return
        if worst is None:  # without modes: each part against the mean of the others
            worst = np.zeros(self._mean.shape, np.float32)
            for score, judged in self._residual_parts:
                r = (score - self._mean) * (self.n / (self.n - 1))
                np.maximum(worst, np.where(judged, r, 0.0).astype(np.float32), out=worst)
        judged_min = min(int(np.count_nonzero(j)) for _, j in self._residual_parts)
        q = error_rate.multiplier_for_rate(
            rate, max(self.n - modes.mode_count(out), 2), max(judged_min, 1))
        out["score_std"] = np.maximum(out["score_std"], worst / np.float32(q)).astype(
            np.float32)

    def _mode_limit(self) -> int:
        """At most this many placement modes: the recipe's ``threshold.placement_modes``
        (0: none) and, for a recipe stating a false-reject rate, no more than keep its
        multiplier within ``max_k`` (each mode costs the σ a degree of freedom: the lot
        must still meet the rate)."""
        spec = getattr(self.recipe, "threshold", None)
        limit = min(int(getattr(spec, "placement_modes", 0) or 0), modes.MAX_MODES,
                    (self.n - 1) // 3)
        rate = getattr(spec, "false_reject_rate", None)
        if rate is None or limit <= 0 or not self._samples:
            return max(limit, 0)
        samples = max(int(np.median(self._samples)), 1)
        while limit > 0 and error_rate.multiplier_for_rate(
                rate, max(self.n - limit, 2), samples) > float(getattr(spec, "max_k", 12.0)):
            limit -= 1
        return limit

    def _noise_level(self) -> float:
        """The taught acquisition noise in the score: the high-pass σ of each good part's
        residual from the lot mean (:func:`pipeline.robust.highpass_sigma`, over the
        samples it was judged on), median over the lot, scaled by √(n/(n−1)) since the
        mean holds the part itself. NaN when it cannot be measured."""
        assert self._mean is not None
        levels = [highpass_sigma(score - self._mean, judged)
                  for score, judged in self._residual_parts]
        levels = [v for v in levels if math.isfinite(v)]
        if len(levels) < 2:
            return float("nan")
        return float(np.median(levels)) * math.sqrt(self.n / (self.n - 1))
