//! The compact transition batch: born in actors, shipped by a transport, stored in replay (spec §4.1).
