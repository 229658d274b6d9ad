//! Throughput of the dynamics learner step and of graph inference, for `skild bench dynamics`.
