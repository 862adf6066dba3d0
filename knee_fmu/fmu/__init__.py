"""FMU slaves (pythonfmu adapters over the knee_fmu API); build them with build_fmu.py."""
