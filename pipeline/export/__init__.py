"""Engine exports of a baked asset folder: one module per engine, each a pure file writer.

:mod:`pipeline.export.registry` lists them (``ENGINES``) and runs one into a folder; the CLI
(``parallax export``) never reaches into an engine module. Conversions: docs/ENGINES.md.
"""
