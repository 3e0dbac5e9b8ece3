"""The comparison layer: the continuum derived from a DEM state, the two models compared,
reports, studies and the command line.

* :mod:`coupling.api` — the surface for notebooks and scripts (load, build, run, read a
  run directory, compare; docs/api.md);
* :mod:`coupling.cli` — the ``demfem`` command line over the same functions;
* :mod:`coupling.homogenise`, :mod:`coupling.boundary_field` — K, C, h_a and the boundary
  conductances from the DEM's contacts; :mod:`coupling.pipeline` — the FEM set up and
  marched to the DEM's outputs; :mod:`coupling.compare`, :mod:`coupling.metrics`,
  :mod:`coupling.verdict` — the comparison, its metrics and its verdict;
* :mod:`coupling.report` — the HTML report (docs/report.md); :mod:`coupling.regression` —
  baselines; :mod:`coupling.sweep`, :mod:`coupling.studies` — parameter studies on Dask
  (docs/studies.md).

Which module owns what: docs/architecture.md. Nothing is imported here: ``demfem list``
loads neither the DEM nor numba.
"""

__all__: list[str] = []
