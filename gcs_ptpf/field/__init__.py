"""Field jobs: plan a mission from a field boundary, know where spraying is on, measure coverage.

- :mod:`gcs_ptpf.field.geometry`: read a field (GeoJSON / KML, WGS-84) into the mission frame.
- :mod:`gcs_ptpf.field.spray`: the ``[spray]`` section, the spray state of every sample, the
  MAVLink commands that switch a sprayer.
- :mod:`gcs_ptpf.field.coverage`: rasterise the flown swaths; coverage, overlap, off-field, gaps.
- :mod:`gcs_ptpf.field.plan`: ``gcs-ptpf plan``, boustrophedon passes over a field.

docs/field-jobs.md describes the geometry and the numbers.
"""
