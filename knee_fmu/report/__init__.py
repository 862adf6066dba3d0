"""Reports and figures: the validation report of a battery (``validation``), the physiological constraints it tables
(``constraints``), the gait co-simulation report (``cosim``) and the plotting helpers (``plotting``)."""
