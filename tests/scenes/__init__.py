"""Synthetic test scenes rendered in numpy, with exact ground truth: in-memory captures of
every rig family for the tests and the benchmarks (never shipped in the extension).

``active`` (structured light, laser, shadow, ToF, spacetime on a sphere on a desk),
``multiview`` (rings of cameras around a sphere with a pit), ``stereo_array`` (a line of
cameras), ``photometric`` (light domes, Helmholtz pairs, chrome and reference spheres),
``sfm`` (orbit scenes and observations), ``surface`` (sphere, torus, bumpy objects, range scans).
"""
