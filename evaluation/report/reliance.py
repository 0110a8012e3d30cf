"""Section "Monocular reliance" of ``dicc report``: how much each model reads depth from the
left view's picture rather than from matching the views, against its accuracy on RDS.

On cue-conflict frames (rdsgen's ``cue`` texture on the protocol test set's statistics and
size: the left view depicts another scene, whose disparity the frames store) each model's
prediction is fitted as a * true + b * cue + c; the index b / (|a| + |b|) is 0 for a pure
matcher and 1 for a network that reads the picture
(:mod:`dicc.evaluation.robustness.cue`). The section declares the protocol test set's
scores it sets the index beside (RDS bad-3, scored once for the RDS tables) and measures the
index itself when it renders: a model run on the cached cue frames, stored with the scores
(key :data:`KEY`) so that ``report.json`` holds each model's index and per-frame fits.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from dicc.errors import ModelError, UsageError
from dicc.evaluation.report.cells import cell, interval
from dicc.evaluation.report.domains import Domain, with_frames
from dicc.evaluation.report.figures import scatter_png
from dicc.evaluation.report.measures import Measure, ReportSection
from dicc.evaluation.report.models import Entry
from dicc.evaluation.report.render import Paragraph, Picture, Section, Table
from dicc.evaluation.report.sections import CI_NOTE
from dicc.evaluation.robustness import cue
from dicc.evaluation.scoring.statistics import NO_VALUE, Interval
from dicc.models.stereo import round_max_disp

if TYPE_CHECKING:
    from dicc.evaluation.report.run import Plan, Scorer

KEY = "cue-conflict"  # the scores' key of a model's reliance, beside its domain keys
RDS_METRIC = "bad_3"


def cue_domain(plan: Plan) -> Domain:
    """The report's cue-conflict frames: ``cue_frames`` fresh frames of the protocol test
    set's statistics, size and disparity range with the ``cue`` texture (rendered once into
    the report's frame cache)."""
    config = plan.config
    params = with_frames(plan.base, config.cue_frames, config.seed, texture="cue", vary=())
    return Domain(KEY, "cue-conflict RDS", f"{config.cue_frames} cue-conflict frame(s) of "
                  f"{params.height}x{params.width} px, disparities {params.min_disp:g}-"
                  f"{params.max_disp:g} px (seed {config.seed})", params=params)


def measures(plan: Plan) -> list[Measure]:
    """The protocol test set (the RDS bad-3 of the table and the scatter); none without
    cue frames."""
    return [Measure(plan.reference, plan.config.frames)] if plan.config.cue_frames else []


def _reliance(plan: Plan, scorer: Scorer, entry: Entry, domain: Domain) -> dict[str, Any]:
    """``entry``'s reliance cell on the cue frames (:func:`cue.reliance_cell`), or its
    ``failed`` reason: a model that cannot take the frames, or whose code fails (noted as
    the model's failure, as in every section)."""
    head = {"model_spec": entry.spec, "domain_key": KEY}
    if entry.stopped:
        return {**head, "status": "failed", "failed": str(entry.failure)}
    frames = scorer.dataset(domain)
    try:
        loaded, _ = entry.at(round_max_disp(frames.max_disp))
        return {**head, **cue.reliance_cell(loaded, frames)}
    except UsageError as err:  # e.g. frames smaller than the network accepts
        return {**head, "status": cue.NOT_TESTED, "reason": f"cannot run: {err}"}
    except ModelError as err:
        scorer.failed(entry, err)
        return {**head, "status": "failed", "failed": str(err)}


def index_of(row: dict[str, Any]) -> Interval:
    """The monocular-reliance index with its interval in a stored reliance row; none
    without one."""
    value = row.get("intervals", {}).get("all", {}).get(cue.METRIC)
    return Interval.from_json(value) or NO_VALUE  # a NaN index is stored as null


def render(plan: Plan, scorer: Scorer) -> Section:
    """The table (model, index [interval], RDS bad-3 [interval]) and the scatter of each
    model's RDS bad-3 against its index."""
    section = Section("4c. Monocular reliance")
    if not plan.config.cue_frames:
        return section.add(Paragraph("Left out (--cue-frames 0)."))
    domain = cue_domain(plan)
    section.add(Paragraph(
        f"On {domain.note}: rdsgen's `cue` texture paints each scene with the left view of "
        "another, photo-textured scene, so that the picture's contours, occlusion edges and "
        "shading depict that scene while matching the two views gives the true disparity. "
        "Each model's prediction is fitted as a * true + b * cue + c on the non-occluded "
        "pixels (a and b shared over frames, c per frame); the index b / (|a| + |b|) is 0 "
        "for a pure matcher and 1 for a network that reads depth from one picture. RDS "
        f"bad-3 is on {plan.reference.label}, the RDS table's column. `dicc robustness "
        "--cue-frames N` measures the index on any data's size and range."))
    rows, points = [], {}
    for entry in plan.available:
        row = _reliance(plan, scorer, entry, domain)
        scorer.scores[(entry.spec, KEY)] = row
        rds = scorer.scores.get((entry.spec, plan.reference.key))
        index = index_of(row)
        why = row.get("failed") or row.get("reason")
        rows.append([entry.shown, index.text() if why is None else f"{row['status']}: {why}",
                     cell(rds, RDS_METRIC, digits=1)])
        points[entry.shown] = (index, interval(rds, RDS_METRIC))
    section.add(Table(["model", "monocular-reliance index", "RDS bad-3 (%)"], rows,
                      caption="Monocular reliance on cue-conflict frames, and RDS accuracy",
                      note=f"{CI_NOTE} A model without an index says why."))
    if any(all(math.isfinite(v.estimate) for v in point) for point in points.values()):
        section.add(Picture("reliance-scatter", scatter_png(
            "RDS accuracy against monocular reliance", "monocular-reliance index (0: matches)",
            "RDS bad-3 (%)", points), "each model's RDS bad-3 against its reliance index"))
    return section


SECTION = ReportSection("monocular reliance", measures, render)
