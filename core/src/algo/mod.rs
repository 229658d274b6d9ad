//! SkiLD learning maths as plain functions over batches (spec §2.4–§3.4).
