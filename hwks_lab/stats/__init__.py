"""Pure array statistics of a cohort: no disk, no Dask, no study folder.

- :mod:`.mantel`: Pearson, Spearman, the Mantel and partial Mantel tests and the bootstrap
  interval of two similarity matrices (``relationship.json``), permuting and resampling
  subjects;
- :mod:`.covariation`: GPA, two-block PLS, RV and ridge CCA on blocks reduced to subject space;
- :mod:`.identification`: which face belongs to this skull (leave-one-out PLS prediction,
  CMC curve, permutation test);
- :mod:`.prediction`: skull -> face prediction (PLS or ridge, nested cross-validation,
  per-vertex errors, identification of held-out faces);
- :mod:`.retrieval`: identity retrieval and separation scores of one similarity matrix;
- :mod:`.options`: :class:`~hwks_lab.stats.options.StatsOptions` (permutations, resamples,
  seed), the one home of their defaults.
"""
