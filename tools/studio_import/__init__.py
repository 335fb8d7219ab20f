"""``hulltrack import``: a studio recording (videos or image folders, a calibration in the
formats studios have) becomes a capture directory the pipeline reads (issue 12 §1).

- ``sources``: one camera's frames from a video or an image folder, the decodable frame
  count, the background plate (per-pixel median);
- ``frame``: the calibration's units (detected from the camera distances) and up axis
  (detected from the cameras' mean up vector), and the rig moved into the project's world
  (metres, z up);
- ``volume``: the carving volume from the cameras' common field of view and the
  silhouettes' triangulated centre;
- ``sanity``: the checks of the sanity report;
- ``run``: ``import_recording``, which does all of it and writes the capture.
"""

from hulltrack.tools.studio_import.run import ImportReport, import_recording

__all__ = ["ImportReport", "import_recording"]
