"""The browser side of genu: the clinicians' dashboard pages and the live viser 3D view."""
