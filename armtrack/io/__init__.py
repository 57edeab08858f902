"""File formats: Opal HDF5, joint-angle and optical CSV, TOML configs, JSON sidecars.

Everything that opens a file lives here; the numerical core takes arrays.
"""
