"""Dataset building from photos and recordings, augmentation, training and evaluation
reports (the only package, with models' export, that uses torch).

What it holds: data folders (:mod:`~training.data`, :mod:`~training.build` from photos,
:mod:`~training.capture` from recordings, :mod:`~training.splits`), negatives and the open
set (:mod:`~training.negatives`, :mod:`~training.openset`, :mod:`~training.calibrate`),
augmentation (:mod:`~training.augment`, :mod:`~training.autoaugment`), the run
(:mod:`~training.train`, :mod:`~training.trainset`, :mod:`~training.checkpoint`,
:mod:`~training.config`), and reports (:mod:`~training.evaluate`, :mod:`~training.metrics`,
:mod:`~training.reports`, :mod:`~training.modelcard`)."""
