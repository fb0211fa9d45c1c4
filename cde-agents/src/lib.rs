//! cde-agents
