"""Studies: the paper's simulation results over ensembles of misaligned rings.

* :mod:`.knob_count` - mean beam size after tuning knobs 1..N (Figs. 3 and 4);
* :mod:`.ga_genes` - SPEA2 with five gene sets compared pairwise (Tables II and III);
* :mod:`.spectrum` - the model's Hessian spectrum and knob 1 (Figs. 1 and 2).

Every study maps a pure per-lattice trial over an executor (:mod:`.executor`),
caches each trial's JSON result on disk (:mod:`.cache`) and writes PNG, JSON,
CSV and a Markdown report beside them.
"""
