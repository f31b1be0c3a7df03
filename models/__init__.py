"""CNN definitions, ONNX export, the onnxruntime classifier and the shipped model files.

What it holds: :mod:`~models.classifier` (the service's classifier, onnxruntime only, never
torch), :mod:`~models.metadata` (what a model file says about itself, its open-set
threshold), :mod:`~models.preprocess` (crops to network input, shared with training),
:mod:`~models.archs` (the architectures by name); with torch (the ``train`` extra):
:mod:`~models.nets` (the networks) and :mod:`~models.export` (checked ONNX export).  The
shipped models, each with its model card: ``default/`` (fruit outlines) and ``tabletop/``
(the generated scenes' objects)."""
