"""The model: the model file's schema (``schema``: tables, keys, ranges, :class:`ModelValidationError`), the articular
surfaces (``surfaces``: femoral mesh, plateau planes, tibial height field), the meniscal rims (``menisci``), the packed
struct the kernels take (``packed``: :class:`Packed`, :func:`pack`) and the loader that orchestrates them (``loader``:
:class:`KneeModel`, :func:`load_model`), the bone geometry (``geometry``) and the bundle paths the loader needs
(``bundle_paths``). Above :mod:`knee_fmu.mechanics` (the loader sets slack lengths from bundle lengths computed by the kernels)."""
