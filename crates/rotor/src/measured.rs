//! UIUC measurement files and validation against them (placeholder, filled next).
