"""Knee mechanics written once, in numba-compatible code (model first, as MuJoCo's ``(m, d)``).

Kernels take the model packed once by :func:`knee_fmu.model.loader.pack` (``m``). One module per concept:
``vector`` (3-vectors as tuples), ``kinematics`` (body poses), ``ligaments`` (Blankevoort law, sphere wrap, bundle paths),
``contact`` (elastic foundation on the plateau planes), ``extensor`` (quadriceps line of action),
``loads`` (external load at the tibia origin), ``assembly`` (the generalized-force map, residual,
analytic Jacobian and its complex-step reference, element records), ``newton`` (the compiled damped Newton). The Python API
(:mod:`knee_fmu.solve.equilibrium`, :mod:`knee_fmu.solve.elements`, ...) calls these kernels; nothing else
computes mechanics.
"""
