//! The model-server role: keeps the last weight versions and broadcasts them to actors.
