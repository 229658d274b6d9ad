//! The actor role: steps vectorised envs, runs the skill/graph policies, infers induced graphs and ships transitions.
