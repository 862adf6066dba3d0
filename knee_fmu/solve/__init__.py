"""Solving the knee: the equilibrium API (``equilibrium``), the FMU's state and continuation (``state``), the
outputs (``outputs``), the model-level view of the elements (``elements``) and the validation battery (``protocols``)."""
