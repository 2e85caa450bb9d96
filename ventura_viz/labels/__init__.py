"""Auto-labelling: breadcrumbs, path-mask fitting, waypoints, caption variants."""
