"""Cohorts to study: the synthetic sample cohort and a folder of CT scans made into one.

- :mod:`.samples` writes the synthetic cohort of ``data_samples/`` (skulls and faces from
  the compact ICT head basis in ``data/``, :mod:`.samples_head`; regions :mod:`.sample_regions`;
  remeshing :mod:`.samples_remesh`; the basis itself derived by :mod:`.samples_derive`);
- :mod:`.ct` turns a folder of CT scans into skull and face meshes and a study manifest.

Both write a manifest (:mod:`hwks_lab.manifest`) that ``hwks-lab study`` reads.
"""
