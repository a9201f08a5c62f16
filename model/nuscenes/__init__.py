"""nuScenes in, through the official devkit, as the same shards the world writes (DESIGN §3).

``python -m model.nuscenes convert`` reads a nuScenes dataroot with ``nuscenes-devkit`` and writes
``OUT/<split>/`` in the world's shard format, so ``WorldReader``, ``model.train`` and
``model.evaluate`` read it unchanged. Importing this package imports neither the devkit nor torch.
"""
