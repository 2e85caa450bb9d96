"""The labelling web app (viser): one module per panel, wired by `server.LabelApp`."""
