"""Shared test helpers: the test data's paths, hand-written meshes, bake read-back utilities.

Test modules import from here (``from helpers.data import mesh_file``: pytest puts ``tests/`` on
``sys.path``), never from each other.
"""
