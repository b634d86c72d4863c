//! Rerun recordings (cargo feature `rerun`). Being written: see the Rerun issue.
