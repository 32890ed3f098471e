"""The studies that are product features, with no command-line plumbing: the paper's Table 1
(:mod:`.table1`), the evaluation on the CMP homogr pairs (:mod:`.homogr`) and the first-order versus
exact accuracy study (:mod:`.accuracy`). The ``dualoutlier`` subcommands of the same names run them."""
