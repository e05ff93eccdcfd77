//! Confusion matrix and the official completion metrics (SPEC §7).
