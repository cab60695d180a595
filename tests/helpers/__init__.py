"""Helpers shared by the tests, importable as ``tests.helpers.<module>`` from the repository
root (pytest puts it on ``sys.path`` via ``pythonpath = ["."]``); no per-folder path hacks.

- `synth`: a synthetic Livox + encoder capture with its truth (sync tests).
- `grading`: grade a sync output against that truth.
- `rigdata`: small rig captures, LVX files and encoder logs (reliability tests).
- `mapping`: a synthetic mapping run and distance-to-surface grading (mapping tests).
"""
