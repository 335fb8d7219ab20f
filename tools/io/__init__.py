"""hulltrack's one I/O layer: every file format and every write, at the edge of the stages.

- ``atomic``: the one atomic writer (files, images, npz, folders) and the stale-temp sweep.
- ``jsonio``: the one JSON sanitizer and JSON file helpers.
- ``capture``: the capture directory (read lazily, written atomically), its derived/ cache.
- ``calibration``: calibration.json and the calibration formats studios have.
- ``hulls``, ``features``, ``silhouettes``: the cached results of reconstruct and describe
  (``HullSet``, ``FeatureSet``, the carved silhouettes' PNGs).

The algorithm classes below this layer (recon, descriptors, motion, tracker) keep only
``to_dict`` / ``from_dict``; the files are written here.
"""
