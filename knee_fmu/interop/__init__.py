"""OpenSim interoperability: reading and writing .mot/.sto tables (``opensim_files``) and exporting the knee as an
OpenSim model (``opensim_export``)."""
