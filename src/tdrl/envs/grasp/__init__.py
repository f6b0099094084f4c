"""PyBullet 6D grasping from point clouds (`tdrl/PandaGrasp-v0`) with a privileged expert.

Importing this package does not import PyBullet; `env` and `expert` do, on first import.
"""
