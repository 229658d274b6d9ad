//! Graph counts and the history of seen sub-graphs (spec §2.2).
