"""Open-set calibration numerics: temperature scaling, the threshold for a false-accept rate."""

from __future__ import annotations

import numpy as np
import pytest

from training.openset import (
    best_known,
    choose_threshold,
    fit_temperature,
    open_set_metrics,
    softmax,
    source_weights,
)


def test_fit_temperature_recovers_the_temperature_labels_were_drawn_with() -> None:
    rng = np.random.default_rng(0)
    logits = rng.normal(0, 4, (4000, 5))
    true_t = 2.5  # labels drawn from softmax(logits / 2.5): the logits are over-confident
    p = softmax(logits, true_t)
    labels = np.array([rng.choice(5, p=row) for row in p], np.int64)
    assert fit_temperature(logits, labels) == pytest.approx(true_t, rel=0.1)
    sharp = np.array([rng.choice(5, p=row) for row in softmax(logits, 0.5)], np.int64)
    assert fit_temperature(logits, sharp) == pytest.approx(0.5, rel=0.15)
    assert fit_temperature(np.zeros((0, 3)), np.zeros(0, np.int64)) == 1.0


def test_softmax_rows_sum_to_one_and_temperature_flattens() -> None:
    z = np.array([[10.0, 0.0, -5.0]])
    assert softmax(z).sum() == pytest.approx(1.0)
    assert softmax(z, 10.0)[0, 0] < softmax(z)[0, 0]


def test_choose_threshold_lets_at_most_the_target_share_through() -> None:
    conf = np.linspace(0.0, 0.99, 100)
    t = choose_threshold(conf, false_accept_rate=0.05, floor=0.0)
    assert (conf >= t).sum() == 5 and t > conf[-6]
    assert choose_threshold(conf, false_accept_rate=0.0, floor=0.0) > 0.99
    # a floor wins over easy negatives
    assert choose_threshold(np.full(50, 0.01), false_accept_rate=0.02, floor=0.5) == 0.5
    assert choose_threshold(np.zeros(0), false_accept_rate=0.02, floor=0.6) == 0.6


def test_open_set_metrics_count_a_rejection_as_a_mistake() -> None:
    m = open_set_metrics(np.array([0.9, 0.8, 0.3, 0.95]), np.array([True, False, True, True]),
                         np.array([0.1, 0.7, 0.2, 0.4]), 0.5)
    assert m["known_accuracy"] == pytest.approx(0.5)  # 0.9 and 0.95: right and accepted
    assert m["known_accepted_rate"] == pytest.approx(0.75)
    assert m["false_accept_rate"] == pytest.approx(0.25)
    assert m["known_n"] == 4 and m["negatives_n"] == 4


def test_best_known_ignores_the_unknown_output() -> None:
    probs = np.array([[0.1, 0.2, 0.7], [0.5, 0.3, 0.2]])
    best, conf = best_known(probs, 2)
    assert best.tolist() == [1, 0] and conf.tolist() == pytest.approx([0.2, 0.5])


def test_source_weights_give_every_source_the_same_say() -> None:
    w = source_weights(["photo/a"] * 8 + ["texture/1", "texture/2"])
    assert w.sum() == pytest.approx(1.0)
    assert w[:8].sum() == pytest.approx(1 / 3) and w[8] == pytest.approx(1 / 3)
    # one hard photo (8 crops at 0.99) no longer sets the threshold alone at a 40 % target
    conf = np.array([0.99] * 8 + [0.1, 0.2])
    assert choose_threshold(conf, false_accept_rate=0.4, floor=0.0) > 0.99
    assert choose_threshold(conf, false_accept_rate=0.4, floor=0.0, weights=w) < 0.99
