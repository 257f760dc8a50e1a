"""``fishnb train``'s detector ends within its time: :class:`fishnb.train.finetune.DetectorReserve` on a fake clock.

The trainer is simulated as ultralytics runs it (steps, the epoch's
validation, a final validation after the stop, then the quality head and the
export), each costing what the fake machine says, also a machine that gets
slower while it trains.  No torch needed, no real training.
"""

import math
from types import SimpleNamespace

import pytest

from fishnb.train.finetune import EXPORT_COST, QUALITY_COST, RESERVE_SLACK, VALIDATION_COST, DetectorReserve

VAL_CROPS, CROP, IMGSZ, BATCH, QUALITY_IMAGES = 24, 320, 1024, 16, 24


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class Trainer:
    def __init__(self, hours: float):
        self.stop, self.epoch = False, 0
        self.args = SimpleNamespace(time=hours)  # ultralytics' time budget, over which it fits its schedule


def _train(window: float, step: float, validation: float, steps_per_epoch: int, slower_after: float = float("inf"), factor: float = 1.0,
           dearer: float = 1.0):
    """The simulated detector phase; returns (its end, the reserve, the true cost of what followed the stop, the trainer's
    time budget in seconds after each epoch).

    The quality head and the export cost ``dearer`` times what :class:`DetectorReserve` prices them at."""
    clock = Clock()
    start = clock.now
    reserve = DetectorReserve(start + window, VAL_CROPS, CROP, IMGSZ, QUALITY_IMAGES, BATCH, clock=clock)

    def spend(seconds):
        clock.now += seconds * (factor if clock.now - start > slower_after else 1.0)

    trainer, budgets = Trainer(window / 3600), []
    while not trainer.stop:
        reserve.on_train_epoch_start(trainer)
        for _ in range(steps_per_epoch):
            spend(step)
            reserve.on_train_batch_end(trainer)
            if trainer.stop:
                break
        reserve.on_train_epoch_end(trainer)
        budgets.append(trainer.args.time * 3600)
        spend(validation)
        reserve.on_fit_epoch_end(trainer)
        trainer.epoch += 1
    stopped = clock.now
    spend(validation)  # ultralytics' final validation of the best checkpoint, which calls on_fit_epoch_end too
    reserve.on_fit_epoch_end(trainer)
    step_at_imgsz = step / (BATCH * CROP**2) * IMGSZ**2
    spend(dearer * QUALITY_IMAGES * QUALITY_COST * step_at_imgsz)
    spend(dearer * EXPORT_COST * step_at_imgsz)
    return clock.now - start, reserve, clock.now - stopped, budgets


def test_the_detector_ends_within_its_time_and_uses_most_of_it():
    used, reserve, after, budgets = _train(window=600, step=2.0, validation=8.0, steps_per_epoch=15, dearer=1.2)
    assert used <= 600
    # the schedule's span is the predicted stop, not the whole window: it has annealed when training stops
    assert all(abs(budget - (reserve.stopped_at - 1000)) < 0.05 * 600 for budget in budgets[1:]) and budgets[-1] < 600 - after
    assert budgets[-1] > reserve.stopped_at - 1000  # and ultralytics' own time check comes after the reserve's stop
    assert reserve.stopped_at - 1000 >= 600 - 1.3 * after - 2 * 2.0  # stopped no earlier than the slack and a step ask
    assert len(reserve.validations) == math.ceil(len(reserve.steps) / 15)  # every epoch's validation, not the final one
    assert sum(reserve.planned.values()) >= after  # the plan at the stop covered what came


def test_a_machine_that_gets_slower_while_training_still_ends_in_time():
    used, reserve, _, _ = _train(window=900, step=2.0, validation=10.0, steps_per_epoch=40, slower_after=200, factor=2.0)
    assert used <= 900
    plain, _, _, _ = _train(window=900, step=2.0, validation=10.0, steps_per_epoch=40)
    assert reserve.stopped_at - 1000 < plain - 100  # it stopped earlier: the slower steps priced the validations again


def test_before_the_first_validation_a_step_prices_the_reserve():
    """A window shorter than an epoch: the stop comes before any validation was measured (which costs a fifth more than priced)."""
    validation = 1.2 * VALIDATION_COST * 2.0 * VAL_CROPS / BATCH
    used, reserve, _, _ = _train(window=200, step=2.0, validation=validation, steps_per_epoch=500)
    assert used <= 200 and 10 < len(reserve.steps) < 500 and len(reserve.validations) == 1  # only the stopped first epoch's


def test_the_reserve_follows_what_was_measured():
    clock = Clock()
    reserve = DetectorReserve(clock.now + 100, VAL_CROPS, CROP, IMGSZ, QUALITY_IMAGES, BATCH, clock=clock)
    reserve.steps = [2.0] * 8
    reserve.validations = [(10.0, 2.0)]
    parts = reserve.parts()
    assert parts["validations"] == pytest.approx(20.0)
    step_at_imgsz = 2.0 / (BATCH * CROP**2) * IMGSZ**2  # 1.28 s: a step's seconds per pixel, times the inference size
    assert parts["quality_head"] == pytest.approx(QUALITY_IMAGES * QUALITY_COST * step_at_imgsz)
    assert parts["export"] == pytest.approx(EXPORT_COST * step_at_imgsz)
    reserve.steps += [4.0] * 8  # the machine became twice as slow: so did everything
    assert reserve.parts()["validations"] == pytest.approx(40.0)
    assert reserve.seconds() == pytest.approx(RESERVE_SLACK * 2 * (20.0 + QUALITY_IMAGES * QUALITY_COST * step_at_imgsz + EXPORT_COST * step_at_imgsz))
    reserve.validations = []
    assert reserve.parts()["validations"] == pytest.approx(2 * VALIDATION_COST * 4.0 * VAL_CROPS / BATCH)  # before the first: priced by the steps
    reserve.quality_images = 0  # no quality classes: no quality head to wait for
    assert reserve.parts()["quality_head"] == 0
