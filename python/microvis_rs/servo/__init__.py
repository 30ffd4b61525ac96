"""Visual servo schemes: IBVC and PBVC."""
