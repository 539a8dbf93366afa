"""Schedules as data: stage lookup, step totals and loss-weight overrides."""

from __future__ import annotations

import pytest

from multiply.training.schedule import (
    LossWeights,
    Schedule,
    Stage,
    default_schedule,
    multiply_schedule,
)


def test_locate_and_total():
    s = Schedule([Stage("a", 3), Stage("b", 5)])
    assert s.total_steps == 8
    assert [s.locate(i) for i in (0, 2, 3, 7)] == [(0, 0), (0, 2), (1, 0), (1, 4)]
    assert s.locate(8) == (1, 5)  # past the end: the last stage, finished
    assert s.locate(100) == (1, 5)


def test_locate_skips_empty_stages():
    s = Schedule([Stage("a", 2), Stage("empty", 0), Stage("c", 1)])
    assert s.locate(2) == (2, 0)


def test_with_overrides():
    base = LossWeights()
    w = base.with_overrides({"mask": 2.0, "in_shape": 0.1})
    assert (w.mask, w.in_shape, w.rgb) == (2.0, 0.1, base.rgb)
    assert base.mask == LossWeights().mask  # the original is unchanged
    with pytest.raises(KeyError):
        base.with_overrides({"not_a_term": 1.0})


@pytest.mark.parametrize("steps", [1, 6, 7, 100, 1500])
def test_default_schedule_total(steps):
    s = default_schedule(steps)
    assert s.total_steps == steps
    assert [st.name for st in s.stages] == ["warmup", "joint"]
    assert not s.stages[0].poses and s.stages[1].poses and s.stages[1].shape


@pytest.mark.parametrize("steps,contact", [(60, 0), (60, 5), (1200, 20)])
def test_multiply_schedule_total(steps, contact):
    s = multiply_schedule(steps, contact)
    assert s.total_steps == steps + 2 * contact
    modes = [st.mode for st in s.stages]
    assert modes.count("contact") == (2 if contact else 0)
    assert s.stages[0].name == "warmup" and s.stages[-1].name == "joint"


@pytest.mark.parametrize("alternation,contact", [(True, True), (False, True), (False, False)])
def test_run_schedule_keeps_the_fitted_shape(alternation, contact):
    """After a body fit no stage updates the shape; without one the method's stages still do."""
    from multiply.pipeline import ReconstructOptions, training_schedule
    from multiply.presets import get_preset

    preset = get_preset("preview")
    opts = ReconstructOptions(alternation=alternation, contact=contact)
    fitted = training_schedule(preset, opts, persons=2, fitted=True)
    unfitted = training_schedule(preset, opts, persons=2, fitted=False)
    assert fitted.total_steps == unfitted.total_steps >= preset.trainer.steps
    assert not any(s.shape for s in fitted.stages)
    assert any(s.shape for s in unfitted.stages)
    assert any(s.alternate for s in unfitted.stages) == alternation
    assert [s.name for s in fitted.stages] == [s.name for s in unfitted.stages]
    preset.keep_fitted_shape = False
    assert any(s.shape for s in training_schedule(preset, opts, persons=2, fitted=True).stages)


@pytest.mark.parametrize("contact", [True, False])
def test_the_overlap_term_goes_with_the_inter_person_terms(contact):
    """``contact=False`` (the ablation's rows before (c), ``--no-contact``) turns the learned
    surfaces' overlap off in every stage; with it on, the stages keep the preset's weight."""
    from multiply.pipeline import ReconstructOptions, training_schedule
    from multiply.presets import get_preset

    preset = get_preset("preview")
    schedule = training_schedule(preset, ReconstructOptions(contact=contact), persons=2, fitted=True)
    weights = [preset.trainer.weights.with_overrides(s.weights).overlap for s in schedule.stages]
    assert weights == [preset.trainer.weights.overlap if contact else 0.0] * len(schedule.stages)
    assert preset.trainer.weights.overlap > 0


def test_fixed_bodies_schedule_trains_fields_only():
    """``refine_bodies=False``: no stage moves poses or shape, the body-only stages are gone."""
    from multiply.pipeline import ReconstructOptions, training_schedule
    from multiply.presets import get_preset

    preset = get_preset("preview")
    moving = training_schedule(preset, ReconstructOptions(), persons=2, fitted=False)
    fixed = training_schedule(preset, ReconstructOptions(refine_bodies=False), persons=2, fitted=False)
    assert any(s.mode == "contact" for s in moving.stages)
    assert not any(s.poses or s.shape for s in fixed.stages)
    assert all(s.fields and s.mode == "render" for s in fixed.stages)
    assert fixed.total_steps == preset.trainer.steps


def test_the_body_fit_runs_on_given_bodies_not_on_perceptions():
    """Perception's bodies are already fitted to the keypoints; refitting them is opt-in."""
    from multiply.pipeline import ReconstructOptions, fits_bodies
    from multiply.presets import get_preset

    preset = get_preset("preview")
    assert fits_bodies(ReconstructOptions(init_from="gt"), preset)
    assert not fits_bodies(ReconstructOptions(init_from="gt", body_fit=False), preset)
    assert not fits_bodies(ReconstructOptions(), preset)  # raw video
    preset.refit_perception = True
    assert fits_bodies(ReconstructOptions(), preset)
    assert not fits_bodies(ReconstructOptions(body_fit=False), preset)
