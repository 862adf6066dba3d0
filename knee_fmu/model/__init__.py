"""The model: the model file's schema and loader (``loader``: :class:`KneeModel`, :func:`load_model`, the packed
constant model :func:`pack`), the bone geometry (``geometry``) and the bundle paths the loader needs (``bundle_paths``).
Above :mod:`knee_fmu.mechanics` (the loader sets slack lengths from bundle lengths computed by the kernels)."""
