"""Your own photographs: structure from motion and import to the MVSNet layout."""

from mvsself.photos.importer import (
    ImportParams,
    ImportSummary,
    check_import_inputs,
    import_colmap,
    undistort_image,
    undistorted_intrinsics,
    undistortion_maps,
)

__all__ = [
    "ImportParams",
    "ImportSummary",
    "check_import_inputs",
    "import_colmap",
    "undistort_image",
    "undistorted_intrinsics",
    "undistortion_maps",
]
