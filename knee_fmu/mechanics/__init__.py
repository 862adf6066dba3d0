"""Knee mechanics written once, in numba-compatible real arithmetic (model first, as MuJoCo's ``(m, d)``).

Kernels take the model packed once by :func:`knee_fmu.model.loader.pack` (``m``) and the solve's data (``d``,
:mod:`.data`). One module per element, each computing its generalized force, its stiffness and its energy:
``ligaments`` (Blankevoort law on straight or sphere-wrapped paths), ``contact`` (elastic foundation on the plateau
planes or the height field), ``meniscus`` (meniscal rims, fixed or mobile), ``extensor`` (the vastii), ``loads``
(external load at the tibia origin); ``kinematics`` (body poses and point motions with their derivatives), ``vector``
(3-vectors as tuples), ``records`` (record columns), ``assembly`` (one loop per element type: residual, analytic
Jacobian, records, energies), ``newton`` (the compiled damped Newton). The complex-step form of the same map is the
tests' oracle (tests/oracle/complex_oracle.py). The Python API (:mod:`knee_fmu.solve.equilibrium`, :mod:`knee_fmu.solve.elements`,
...) calls these kernels; nothing else computes mechanics.
"""
