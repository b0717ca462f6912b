"""The mutation run's configuration: module groups, their test subsets, and the mutants.

A *group* names the files it mutates (for ``--auto``) and the small, fast test subset that
runs against each of its mutants. A *mutant* is one meaningful one-line change of the code
(a wrong formula, axis, constant or branch; an option that is dropped on the way), written
as ``(file, find, replace, what)``: ``find`` must occur exactly once in the file (or once
after the text ``after``). Mark a mutant ``equivalent="why"`` when no test can tell it from
the original; it is still run (it must survive) and is left out of the kill rate.

To cover a new module (the study statistics of issue 14, say), add its file to a group (or a
new group with its tests) and a few mutants of what it computes; ``--auto`` also generates
operator, comparison and constant mutants of every file of a group.
"""

from __future__ import annotations

GROUPS = {
    "measure": {
        "files": ["hwks_lab/measure.py"],
        "tests": ["tests/test_measure_truths.py", "tests/test_measure.py"] + [
            f"tests/test_similarity.py::{t}" for t in (
                "test_symmetric_and_identical_is_one", "test_rigid_motion_does_not_change_similarity",
                "test_more_deformed_is_less_similar")],
    },
    "stats": {
        "files": ["hwks_lab/stats/mantel.py"],
        "tests": ["tests/test_stats_exact.py"] + [f"tests/test_study.py::{t}" for t in (
            "test_correlations_match_scipy", "test_mantel_of_a_matrix_with_itself_has_the_smallest_p",
            "test_mantel_p_is_uniform_under_independence", "test_subject_permutation_moves_whole_subjects",
            "test_within_subject_pairs_are_left_out")] + [
            f"tests/test_covariation.py::{t}" for t in (
                "test_partial_mantel_equals_a_residual_regression",
                "test_partial_mantel_p_matches_enumeration",
                "test_partial_mantel_without_variation_in_the_control_is_nan",
                "test_permutation_p_matches_enumeration")],
    },
    # issue 14: covariation of skull and face blocks (PLS, RV, CCA, GPA, identification)
    "covariation": {
        "files": ["hwks_lab/stats/covariation.py", "hwks_lab/stats/identification.py",
                  "hwks_lab/studies/covariation_study.py"],
        "tests": ["tests/test_covariation.py", "tests/test_covariation_study.py"],
    },
    "descriptors": {
        "files": ["hwks_lab/descriptors/gps.py", "hwks_lab/descriptors/hks.py",
                  "hwks_lab/descriptors/wks.py", "hwks_lab/descriptors/hwks.py",
                  "hwks_lab/descriptors/grids.py", "hwks_lab/descriptors/kernels.py"],
        "tests": ["tests/test_descriptors.py", "tests/test_spectral_truths.py",
                  "tests/test_doctests.py", "-m", "not slow"],
    },
    "spectral": {
        "files": ["hwks_lab/spectral/laplacian.py", "hwks_lab/spectral/eigensolvers.py",
                  "hwks_lab/spectral/spectrum.py", "hwks_lab/spectral/__init__.py"],
        "tests": ["tests/test_spectral.py", "tests/test_spectral_truths.py", "tests/test_cache.py",
                  "-m", "not slow"],
    },
    # issue 28: the cohort step of template studies (repair, consistent refinement, leave-out)
    "cohort": {
        "files": ["hwks_lab/studies/cohort_maps.py", "hwks_lab/correspondence/consistent.py",
                  "hwks_lab/correspondence/map_repair.py", "hwks_lab/correspondence/map_guard.py",
                  "hwks_lab/studies/planners.py"],
        "tests": ["tests/test_consistent_maps.py", "tests/test_template_study.py", "-k",
                  "cohort or repair or refine or spoil or turned or mirrored or smooth or leak "
                  "or slid or refused_before or moving_nearest or second_search or poorly or guard "
                  "or rougher or tolerates"],
    },
    # issue 28: pair maps from the subject maps (composed, a ZoomOut run, the smoother one)
    "pairmaps": {
        "files": ["hwks_lab/correspondence/template.py", "hwks_lab/studies/template_maps.py",
                  "hwks_lab/correspondence/options.py"],
        "tests": ["tests/test_template.py", "tests/test_template_study.py",
                  "tests/test_option_defaults.py", "-k",
                  "slid or composed or via or pair_maps or nearer_the_truth"],
    },
    # issue 26: the pair phase in tiles, wider where the row cap binds
    "tiles": {
        "files": ["hwks_lab/studies/blocks.py"],
        "tests": ["tests/test_study_blocks.py"],
    },
    # options that must reach the similarity through every path (study, morph, tune, CLI)
    "pipeline": {
        "files": [],
        "tests": ["tests/test_weighted_paths.py"],
    },
}


def M(group, file, find, replace, what, after=None, equivalent=None):
    return {"group": group, "file": file, "find": find, "replace": replace, "what": what,
            "after": after, "equivalent": equivalent}


_ME = "hwks_lab/measure.py"
_ST = "hwks_lab/stats/mantel.py"
_GR = "hwks_lab/descriptors/grids.py"
_CV = "hwks_lab/stats/covariation.py"
_ID = "hwks_lab/stats/identification.py"
_CS = "hwks_lab/studies/covariation_study.py"
_HW = "hwks_lab/descriptors/hwks.py"
_LA = "hwks_lab/spectral/laplacian.py"
_EI = "hwks_lab/spectral/eigensolvers.py"
_CM = "hwks_lab/studies/cohort_maps.py"
_CO = "hwks_lab/correspondence/consistent.py"
_MR = "hwks_lab/correspondence/map_repair.py"
_MG = "hwks_lab/correspondence/map_guard.py"
_TP = "hwks_lab/correspondence/template.py"
_TM = "hwks_lab/studies/template_maps.py"

MUTANTS = [
    # --- similarity (SPEC section 5) ---------------------------------------------------
    M("measure", _ME, "w = w / w.sum()", "w = w", "weighted z-score: weights not normalised"),
    M("measure", _ME, "mu = w @ F", "mu = F.mean(axis=0)", "weighted z-score: plain mean"),
    M("measure", _ME, "sd = np.sqrt(w @ (F - mu) ** 2)", "sd = F.std(axis=0)",
      "weighted z-score: plain standard deviation"),
    M("measure", _ME, "sd = F.std(axis=0)", "sd = F.std(axis=0, ddof=1)", "z-score: sample std (ddof=1)"),
    M("measure", _ME, "mu = F.mean(axis=0)", "mu = F.mean()", "z-score: mean over all columns"),
    M("measure", _ME, "Z[:, flat] = 0.0", "Z[:, flat] = 1.0", "constant column not zeroed"),
    M("measure", _ME, 'u = np.asarray(u, dtype=np.float64).ravel(order="F")',
      'u = np.asarray(u, dtype=np.float64).ravel(order="C")', "cosine: columns stacked differently"),
    M("measure", _ME, "c = float(np.dot(u, v) / (nu * nv))", "c = float(np.dot(u, v) / (nu * nu))",
      "cosine: wrong norm"),
    M("measure", _ME, "return float(1.0 - min(1.0, max(-1.0, c)))", "return float(1.0 - abs(c))",
      "cosine distance of abs(cos) (sign dropped)"),
    M("measure", _ME, "return 1.0 / (1.0 + float(distance))", "return 1.0 / (1.0 + float(distance) ** 2)",
      "eq. 18: squared distance"),
    M("measure", _ME, "return 1.0 / (1.0 + float(np.sqrt(np.sum((a - b) ** 2))))",
      "return 1.0 / (1.0 + float(np.sum((a - b) ** 2)))", "eq. 19: sqrt dropped"),
    M("measure", _ME, "return 0.5 * (d_pq + d_qp), d_pq, d_qp", "return d_pq, d_pq, d_qp",
      "one direction instead of the symmetrised distance"),
    M("measure", _ME, "d_qp = cosine_distance(Zq, Zp[p2p_qp])", "d_qp = cosine_distance(Zq[p2p_pq], Zp)",
      "Q->P direction through the inverse of P->Q"),
    M("measure", _ME, "a.spectrum.mass if weighted else None,\n", "None,\n",
      "the pair comparison ignores weighted=True"),
    M("measure", _ME, "out[name] = (d, d_ba, d_ab) if swapped else (d, d_ab, d_ba)",
      "out[name] = (d, d_ab, d_ba)", "directions not swapped back after the canonical order"),
    M("measure", _ME, "points=int(len(pm.p2p_ab) + len(pm.p2p_ba))", "points=int(len(pm.p2p_ab))",
      "points of one direction only"),
    M("measure", _ME, "swapped = p.mesh.content_hash() > q.mesh.content_hash()", "swapped = False",
      "no canonical order (ZoomOut depends on the order of the meshes)"),
    # --- statistics ---------------------------------------------------------------------
    M("stats", _ST, "null[t] = _pearson(x, rank(B[p[iu], p[ju]]))", "null[t] = _pearson(x, rank(B[p[iu], ju]))",
      "Mantel permutes rows only"),
    M("stats", _ST, "np.sum(null >= obs - 1e-12, axis=0)", "np.sum(null > obs + 1e-12, axis=0)",
      "permutation p (Mantel, partial Mantel, PLS, RV): ties not counted"),
    M("stats", _ST, "np.sum(null >= obs - 1e-12, axis=0)",
      "np.sum(np.abs(null) >= np.abs(obs) - 1e-12, axis=0)",
      "permutation p two-sided instead of one-sided"),
    M("stats", _ST, "(1 + np.sum(null >= obs - 1e-12, axis=0)) / (1 + len(null))",
      "np.sum(null >= obs - 1e-12, axis=0) / len(null)", "permutation p without the +1"),
    M("stats", _ST, 'rank = rankdata if method == "spearman" else (lambda x: x)', "rank = (lambda x: x)",
      "Mantel Spearman computes Pearson"),
    M("stats", _ST, "return _pearson(rankdata(np.asarray(A)[iu, ju]), rankdata(np.asarray(B)[iu, ju]))",
      "return _pearson(np.asarray(A)[iu, ju], np.asarray(B)[iu, ju])", "Spearman computes Pearson"),
    M("stats", _ST, 'ms = mantel(A, B, subjects, permutations, seed, method="spearman")',
      "ms = mantel(A, B, subjects, permutations, seed)", "relationship: Spearman Mantel is Pearson's"),
    M("stats", _ST, "rng = np.random.default_rng(seed)\n    null", "rng = np.random.default_rng()\n    null",
      "Mantel ignores its seed"),
    M("stats", _ST, "[(1 - level) / 2, (1 + level) / 2]", "[(1 + level) / 2, (1 - level) / 2]",
      "bootstrap interval inverted"),
    M("stats", _ST, "[(1 - level) / 2, (1 + level) / 2]", "[(1 - level) / 2, (1 - level) / 2]",
      "bootstrap interval collapsed"),
    M("stats", _ST, "[(1 - level) / 2, (1 + level) / 2]", "[1 - level, level]",
      "bootstrap quantiles of a one-sided level"),
    M("stats", _ST, "pick = rng.integers(0, len(names), len(names))", "pick = np.arange(len(names))",
      "bootstrap does not resample"),
    M("stats", _ST, "keep = (subj[iu] != subj[ju]) & (draw[iu] != draw[ju])",
      "keep = draw[iu] != draw[ju]", "bootstrap pairs two copies of one subject"),
    M("stats", _ST, "keep = (subj[iu] != subj[ju]) & (draw[iu] != draw[ju])",
      "keep = subj[iu] != subj[ju]", "bootstrap: draw test dropped",
      equivalent="two copies of one subject have the same subject label, so the subject "
      "test already leaves them out"),
    M("stats", _ST, "iu, ju = np.triu_indices(len(s), k=1)\n    keep = s[iu] != s[ju]",
      "iu, ju = np.triu_indices(len(s), k=0)\n    keep = s[iu] != s[ju]", "pairs include the diagonal",
      equivalent="a row is always of its own subject: the subject test removes the diagonal"),
    M("stats", _ST, "keep = s[iu] != s[ju]", "keep = s[iu] == s[iu]", "within-subject pairs kept"),
    M("stats", _ST, "perm[order[src]] = order[dst]", "perm[order[src]] = order[dst][::-1]",
      "a moved subject's rows reversed"),
    M("stats", _ST, "den = np.sqrt((x @ x) * (y @ y))", "den = (x @ x) * (y @ y)", "Pearson: sqrt dropped"),
    M("stats", _ST, '"subjects": int(len(set(subjects)))', '"subjects": int(len(subjects))',
      "relationship counts rows as subjects"),
    M("stats", _ST, "boot = bootstrap(A, B, subjects, resamples, seed=seed)",
      "boot = bootstrap(B, B, subjects, resamples, seed=seed)", "bootstrap of the wrong matrices"),
    # --- covariation (issue 14) ---------------------------------------------------------
    M("covariation", _CV, '"singular_value": float(d[k] / (n - 1))', '"singular_value": float(d[k] / n)',
      "PLS singular value of X^T Y / n, not / (n - 1)"),
    M("covariation", _CV, "float(d[k] ** 2 / total)", "float(d[k] / np.sqrt(total))",
      "PLS covariance fraction of d, not d^2"),
    M("covariation", _CV, "rp = _pls_core(Kx, Ky[perm], m)[3]", "rp = _pls_core(Kx[perm], Ky[perm], m)[3]",
      "PLS permutes both blocks together (no re-pairing)"),
    M("covariation", _CV, "r = _column_corr(Kx @ A[:, :m], Ky @ Bt[:m].T)",
      "r = _column_corr(Kx @ A[:, :m], Ky @ Bt[:m][::-1].T)", "r-PLS of unpaired axes"),
    M("covariation", _CV, "(allv[0] - allv.mean(axis=0)) / sd", "(allv[0] - allv[1:].mean(axis=0)) / sd",
      "effect size centred without the observed value"),
    M("covariation", _CV, "sd = allv.std(axis=0)", "sd = allv.var(axis=0)", "effect size over the variance"),
    M("covariation", _CV, "null[t] = (Gx * Gy[np.ix_(perm, perm)]).sum() / den",
      "null[t] = (Gx * Gy[perm]).sum() / den", "RV permutes rows only"),
    M("covariation", _CV, "den = np.sqrt((Gx * Gx).sum() * (Gy * Gy).sum())",
      "den = (Gx * Gx).sum() * (Gy * Gy).sum()", "RV: sqrt dropped"),
    M("covariation", _CV, "C = C - C.mean(axis=0)  #", "C = C  #", "subject space: block not centred"),
    M("covariation", _CV, "keep = lam > rtol ** 2 * lam[0]", "keep = lam > rtol * lam[0]",
      "subject space drops directions with s < 1e-3 s_max"),
    M("covariation", _CV, "P = P / size[:, None, None]", "P = P", "GPA: no scaling to unit size"),
    M("covariation", _CV, "P = np.stack([x @ procrustes(x, mean)[0].T for x in P])",
      "P = np.stack([x @ procrustes(x, mean)[0] for x in P])", "GPA rotates the wrong way"),
    M("covariation", _CV, "if moved < tol:", "if True:", "GPA stops after one iteration"),
    M("covariation", _CV, "lam = ridge * float(np.mean(s ** 2))", "lam = ridge", "CCA ridge not relative to the variance"),
    M("covariation", _CV, "lam = ridge * float(np.mean(s ** 2))", "lam = 0.0", "CCA ridge ignored"),
    M("covariation", _CV, "best = int(np.nanargmax(scores))", "best = int(np.nanargmin(scores))",
      "CCA chooses the worst ridge"),
    M("covariation", _CV, "tx[te] -= tx[te].mean()", "tx[te] -= 0.0",
      "CCA cross-validation: fold scores pooled uncentred (sign of each fold's pair matters)"),
    M("covariation", _CV, "a, b = _cca_fit(Kx[tr], Ky[tr], ridge, 1)", "a, b = _cca_fit(Kx, Ky, ridge, 1)",
      "CCA cross-validation fitted on every subject (leakage)"),
    M("covariation", _CV, "fold = np.random.default_rng(seed).permutation(n) % folds",
      "fold = np.arange(n) % folds", "CCA folds ignore the seed"),
    M("covariation", _ID, "return my + (np.atleast_2d(Kx_new) - mx) @ W @ B",
      "return my + np.atleast_2d(Kx_new) @ W @ B", "prediction: new skull not centred"),
    M("covariation", _ID, "[0][:, :components]  # (rx, c)", "[0][:, :1]  # (rx, c)",
      "prediction ignores the number of components"),
    M("covariation", _ID, "return np.random.default_rng(seed).permutation(n) % folds",
      "return np.arange(n) % folds", "identification folds ignore the seed"),
    M("covariation", _ID, '"chance": float(np.mean(1.0 / gallery))', '"chance": 1.0 / n',
      "identification chance of the whole cohort, not of the gallery"),
    M("covariation", _ID, "(ranker(rng.permutation(n))[0] == 1)", "(ranker(None)[0] == 1)",
      "identification p without permutation"),
    M("covariation", _ID, "    W[:, idx, idx] = 0\n", "", "similarity ranking: the face's own entry kept"),
    M("covariation", _ID, "return (D <= np.diag(D)[:, None] + 1e-12).sum(axis=1)",
      "return 1 + (D < np.diag(D)[:, None] - 1e-12).sum(axis=1)", "ties count for the own face"),
    M("covariation", _CS, "if s not in chosen or (neutral and not chosen[s][1]):", "if s not in chosen:",
      "a subject enters with its first row, not its neutral row"),
    M("covariation", _CS, 'zscore(row, source=f"{name} row {i}").ravel()', "row.ravel()",
      "field block not z-scored per subject"),
    M("covariation", _CS, "return cv.gpa(P).reshape(len(P), -1)", "return np.asarray(P).reshape(len(P), -1)",
      "shape block without GPA"),
    M("covariation", _CS, "rows = np.flatnonzero(g == label)", "rows = np.arange(len(g))",
      "per-group statistics over every subject"),
    M("stats", _ST, "bp = B[p[iu], p[ju]]", "bp = b", "partial Mantel does not permute"),
    M("stats", _ST, "return float((ab - ac * bc) / den)", "return float((ab + ac * bc) / den)",
      "partial correlation with the wrong sign"),
    M("stats", _ST, "null[t] = _partial(_pearson(a, bp), ac, _pearson(bp, c))",
      "null[t] = _partial(_pearson(a, bp), ac, _pearson(b, c))", "partial Mantel: control term not permuted"),
    M("stats", _ST, "return (g[:, None] != g[None, :]).astype(np.float64)",
      "return (g[:, None] == g[None, :]).astype(np.float64)", "group matrix inverted",
      equivalent="C -> 1 - C flips the signs of r_AC and r_BC together: the partial r is the same"),
    # --- descriptors --------------------------------------------------------------------
    M("descriptors", "hwks_lab/descriptors/gps.py", "return evecs / np.sqrt(evals)[None, :]",
      "return evecs / evals[None, :]", "GPS divides by lambda, not sqrt(lambda)"),
    M("descriptors", "hwks_lab/descriptors/gps.py", "evals, evecs = evals[:n_eigen], evecs[:, :n_eigen]",
      "evals, evecs = evals[-n_eigen:], evecs[:, -n_eigen:]", "GPS n_eigen keeps the last pairs"),
    M("descriptors", "hwks_lab/descriptors/hks.py", "coefs = np.exp(-np.outer(t, evals))",
      "coefs = np.exp(-np.outer(t, np.sqrt(evals)))", "HKS: exp(-sqrt(lambda) t)"),
    M("descriptors", "hwks_lab/descriptors/hks.py", "coefs = coefs / coefs.sum(axis=1, keepdims=True)",
      "coefs = coefs / coefs.sum(axis=0, keepdims=True)", "scaled HKS normalised over the wrong axis"),
    M("descriptors", _GR, "np.geomspace(4 * np.log(10) / evals.max()", "np.geomspace(2 * np.log(10) / evals.max()",
      "heat times: wrong smallest time"),
    M("descriptors", "hwks_lab/descriptors/wks.py", "scale = 1.0 / g.sum(axis=1) if scaled",
      "scale = 1.0 / g.max(axis=1) if scaled", "WKS: normalisation C_e dropped"),
    M("descriptors", "hwks_lab/descriptors/wks.py", "return e, float(s if sigma is None else sigma)",
      "return e, float(s)", "WKS ignores an explicit sigma"),
    M("descriptors", _GR, "/ (2.0 * sigma**2)  # (N, K)", "/ (sigma**2)  # (N, K)",
      "log-normal filter without the 2"),
    M("descriptors", _GR, "sigma = c * (b - a) / (n + 4 * c)", "sigma = c * (b - a) / (n + 2 * c)",
      "paper grid: wrong delta"),
    M("descriptors", _GR, "energies = np.linspace(a + 2 * sigma, b - 2 * sigma, n)",
      "energies = np.linspace(a + sigma, b - sigma, n)", "paper grid: wrong margin",
      after='if grid == "paper":'),
    M("descriptors", _GR, '"paper": 7.0', '"paper": 6.0', "paper grid: variance factor 6"),
    M("descriptors", _GR, "energies = np.linspace(a, b / 1.02, n)", "energies = np.linspace(a, b, n)",
      "aubry grid without its /1.02"),
    M("descriptors", _HW, "(2 * log_ev - e_high - e_low)", "(2 * log_ev - e_high + e_low)",
      "HWKS factor H_e: wrong exponent"),
    M("descriptors", _HW, "+ lw[:, 0] - lw[:, 1]", "+ lw[:, 1] - lw[:, 0]", "HWKS ratio inverted"),
    M("descriptors", _HW, "return float(e[H - 1]), float(e[L - 1]), sigma", "return float(e[H]), float(e[L]), sigma",
      "HWKS levels off by one"),
    M("descriptors", _HW, "return np.log(num) - np.log(g.sum(axis=1))[None, :]", "return np.log(num)",
      "HWKS: WKS normalisation dropped"),
    M("descriptors", "hwks_lab/descriptors/kernels.py", "idx = np.flatnonzero(evals > spectrum.zero_tol)",
      "idx = np.flatnonzero(evals > -1.0)", "zero eigenvalues enter the descriptors"),
    M("descriptors", "hwks_lab/descriptors/kernels.py", "np.square(rows, out=sq)", "np.abs(rows, out=sq)",
      "kernel product of abs(phi) instead of phi^2"),
    M("descriptors", "hwks_lab/descriptors/kernels.py", "FLUSH = 1e-200", "FLUSH = 1e-3",
      "flushes weights that matter"),
    # --- spectra ------------------------------------------------------------------------
    M("spectral", _EI, "s = np.sign(third)", "s = -np.sign(third)", "sign rule: third moment negative"),
    M("spectral", _EI, "s[weak] = np.sign(evecs[idx, np.flatnonzero(weak)])",
      "s[weak] = -np.sign(evecs[idx, np.flatnonzero(weak)])", "sign rule fallback: largest entry negative"),
    M("spectral", _EI, 'norms = np.sqrt(np.einsum("i,ik,ik->k", M, evecs, evecs))',
      'norms = np.sqrt(np.einsum("ik,ik->k", evecs, evecs))', "eigenvectors Euclidean-normalised"),
    M("spectral", _EI, "subset_by_index=[0, k - 1]", "subset_by_index=[1, k]", "dense solver skips lambda_0"),
    M("spectral", _EI, "return 1e-8 * max(float(np.max(np.abs(evals))), area_scale(area), 1e-300)",
      "return 1e-2 * max(float(np.max(np.abs(evals))), area_scale(area), 1e-300)",
      "zero tolerance too large"),
    M("spectral", _LA, "w = 0.5 * np.concatenate([cot[:, 0], cot[:, 1], cot[:, 2]])",
      "w = np.concatenate([cot[:, 0], cot[:, 1], cot[:, 2]])", "cotangent weights without 1/2"),
    M("spectral", _LA, "diag = -np.asarray(off.sum(axis=1)).ravel()", "diag = np.asarray(off.sum(axis=1)).ravel()",
      "stiffness diagonal of the wrong sign"),
    M("spectral", _LA, 'cot[:, 0] = np.einsum("ij,ij->i", e2, -e1)', 'cot[:, 0] = np.einsum("ij,ij->i", e2, e1)',
      "cotangent of corner 0 of the wrong sign"),
    M("spectral", _LA, "per_corner = np.repeat(area[:, None] / 3.0, 3, axis=1)",
      "per_corner = np.repeat(area[:, None] / 2.0, 3, axis=1)", "barycentric mass: area / 2"),
    M("spectral", _LA, "per_corner[:, 0] = (l2[:, 1] * cot[:, 1] + l2[:, 2] * cot[:, 2]) / 8.0",
      "per_corner[:, 0] = (l2[:, 1] * cot[:, 1] + l2[:, 2] * cot[:, 2]) / 4.0", "Voronoi area / 4"),
    M("spectral", _LA, "area[any_obtuse, None] / 2.0,", "area[any_obtuse, None] / 3.0,",
      "mixed area: obtuse corner gets a third"),
    M("spectral", "hwks_lab/spectral/spectrum.py", 'first = int(np.searchsorted(self.eigenvalues, self.zero_tol, side="right"))',
      'first = int(np.searchsorted(self.eigenvalues, self.zero_tol, side="left"))', "nonzero(): searchsorted side",
      equivalent="differs only where an eigenvalue equals zero_tol exactly (1e-8 of the largest "
      "eigenvalue), which no computed spectrum hits"),
    M("spectral", "hwks_lab/spectral/spectrum.py", "return self.eigenvalues[first:], self.eigenvectors[:, first:]",
      "return self.eigenvalues[first:], self.eigenvectors[:, :self.k - first]", "nonzero(): wrong eigenvectors"),
    # --- one cached spectrum per mesh for every smaller k (issue 26) -----------------------
    M("spectral", "hwks_lab/spectral/__init__.py", 'evals = arrays["eigenvalues"][:k]',
      'evals = arrays["eigenvalues"][-k:]', "truncation keeps the largest eigenvalues"),
    M("spectral", "hwks_lab/spectral/__init__.py",
      "yield from (c for c in _cached_ks(store, h, laplacian_type, mass) if c > k)",
      "yield from (c for c in _cached_ks(store, h, laplacian_type, mass) if c < k)",
      "a smaller cached spectrum serves a larger k"),
    M("spectral", "hwks_lab/spectral/__init__.py", "| {int(k)})", "| set())",
      "the index never records a k"),
    # --- the cohort step of template studies (issue 28) ---------------------------------
    M("cohort", _CM, '"repaired" if i in rep.repaired else',
      '"repaired" if i in rep.still_suspect else',
      "status: still-suspect maps called repaired"),
    M("cohort", _CM, 'if status == "repaired":', 'if status == "ok":',
      "a redone map is used without ZoomOut from it"),
    M("cohort", _MG, "return lr <= tol * lo, median, tol", "return lr >= tol * lo, median, tol",
      "the guard keeps the rougher map"),
    M("cohort", _MG, "tol = float(tolerance) if median <= ratio else 1.0",
      "tol = float(tolerance) if median >= ratio else 1.0",
      "the guard tolerates rougher refined maps where the cohort finds them rough"),
    M("cohort", _MG, "MF = template_spectrum.mass[:, None] * F", "MF = F",
      "smoothness leak without the template's mass"),
    M("cohort", _CO, "        if scores[i] <= bound:\n            continue",
      "        if scores[i] >= bound:\n            continue",
      "the second search searches the well-fitted subjects"),
    M("cohort", _CO, "        if best > bound:\n            poor.append(i)",
      "        if best > 10 * bound:\n            poor.append(i)",
      "poorly-fitted bound ten times too loose"),
    M("cohort", _CO, "                        found, best = cand, s",
      "                        found = cand",
      "the second search keeps any start better than the first, not the best"),
    M("cohort", _MR, "if m_new <= factor * median and not", "if m_new >= factor * median and not",
      "a redone map kept only when it is still out of range"),
    M("cohort", _MR, "mis[i] > factor * median or", "mis[i] > 10 * factor * median or",
      "suspect bound ten times too loose"),
    M("cohort", _CO, ">= (self.reach - moved) * (1.0 - 1e-9)", ">= self.reach * (1.0 - 1e-9)",
      "the pose search's nearest points trust candidates that the query moved away from"),
    M("cohort", _CO, "key = tuple(p)  # sums", "key = tuple(p[:3])  # sums",
      "the pose search's memory forgets the shifts"),
    M("cohort", "hwks_lab/studies/planners.py", "if h in bad and i not in",
      "if h not in bad and i not in", "leave-out removes the good rows"),
    M("cohort", _CO, "trusted = [int(i) for i in np.argsort(scores)[:n_trust]]",
      "trusted = [int(i) for i in np.argsort(-scores)[:n_trust]]",
      "the worst-scored subjects form the shape model"),
    M("cohort", _CM, '            status[i] = f["status"]', '            status[i] = status[i]',
      "a finished map's status (kept) is not recorded"),
    M("cohort", _CM,
      "planner.poorly_fitted = [] if ref is None else [hashes[i] for i in ref.poorly_fitted]",
      "planner.poorly_fitted = []", "the poorly fitted rows never leave the study"),
    M("cohort", "hwks_lab/correspondence/options.py",
      "if self.leave_out_poorly_fitted and COHORT_MAPS[1] not in modes:",
      "if self.leave_out_poorly_fitted and COHORT_MAPS[1] in modes:",
      "leaving out poorly fitted rows is refused with consistent maps, allowed without"),
    M("cohort", "hwks_lab/studies/planners.py",
      "check_required_k([resolve_correspondence(tm.TEMPLATE_CORRESPONDENCE)], options.k)",
      "check_required_k([], options.k)", "a -k too small for the subject maps is not refused"),
    # --- pair maps from the subject maps (issue 28) ---------------------------------------
    M("pairmaps", _TP, "zo = zo.set_params(k_init=min(ZOOMOUT_START_K, zo.k_final))",
      "zo = zo.set_params(k_init=zo.k_final)",
      "the ZoomOut run from a composed map starts at its final size"),
    M("pairmaps", _TP, 'kept = "zoomout" if leak["zoomout"] < leak["composed"] else "composed"',
      'kept = "zoomout" if leak["zoomout"] > leak["composed"] else "composed"',
      "smoother pair maps keep the rougher map"),
    M("pairmaps", _TM, "score=False, pair_maps=self.pair_maps,",
      "score=False, pair_maps=PAIR_MAPS[0],", "a study ignores pair_maps"),
    M("pairmaps", _TM,
      'pairs = "" if self.pair_maps == PAIR_MAPS[0] else f", pair_maps={self.pair_maps}"',
      'pairs = ""', "the pair cache key ignores pair_maps (stale pairs are read)"),
    M("pairmaps", _TP, "if refine is not None and mode == PAIR_MAPS[1]:",
      "if refine is not None and mode == PAIR_MAPS[2]:",
      "refine with ZoomOut-run pair maps accepted (and refused with smoother ones)"),
    # --- the pair tiles (tests/test_study_blocks.py) -------------------------------------
    M("tiles", "hwks_lab/studies/blocks.py", "out.setdefault((u // b, v // w), {})",
      "out.setdefault((u // b, v // b), {})", "tiles ignore their width"),
    M("tiles", "hwks_lab/studies/blocks.py",
      "w = b * max(1, (n * n) // (8 * max(1, int(workers)) * b * b))", "w = b",
      "the rule never widens the tiles"),

    # --- options that must reach every path (tests/test_weighted_paths.py) ---------------
    M("pipeline", "hwks_lab/morph.py", "weighted=weighted,", "weighted=False,",
      "morph curves ignore weighted=True"),
    M("pipeline", "hwks_lab/studies/tasks.py", "compare_pair(md_i, md_j, weighted=weighted,",
      "compare_pair(md_i, md_j, weighted=False,",
      "study pairs ignore weighted=True"),
    M("pipeline", "hwks_lab/tuning.py", "similarity_matrix(prepared, p, weighted=weighted)",
      "similarity_matrix(prepared, p)", "tune ignores weighted=True"),
    M("pipeline", "hwks_lab/cli/similarity_verbs.py", "weighted=args.weighted, cache=", "weighted=False, cache=",
      "the similarity verb ignores --weighted"),
]

#: generated (``--auto``) mutants that no test can tell from the original:
#: (file, text of the mutated line, change) -> why
AUTO_EQUIVALENT = {
    (_ST, "if den > 0 else", "Gt -> GtE"):
        "den is a product of two sums of squares: den >= 0 differs only at den == 0, where "
        "x @ y is 0 too and 0 / 0 gives the same nan",
    (_ST, "null >= r - 1e-12", "GtE -> Gt"):
        "differs only where a permuted r equals r - 1e-12 exactly",
    (_ST, "null >= r - 1e-12", "constant 1e-12 -> 2e-12"):
        "the tie tolerance: correlations that differ by 1e-12..2e-12 are ties of rounding either way",
}
