//! Attention dynamics model and point-wise CMI graph inference (spec §2.1).
