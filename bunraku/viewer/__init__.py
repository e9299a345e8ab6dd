"""``bunraku view``: a WebGL2 viewer for a bundle, served from this machine."""
