"""The companion design package: thickness models learned from campaigns (``design.models``) and the
geometry pipeline (skeleton, cross-sections, thickness field, non-uniform hollowing)."""
