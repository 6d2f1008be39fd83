"""Reporting (Section 4, Appendix C.6), host-side NumPy only: statistics over seeds (IQM and
stratified-bootstrap CIs), learning curves and tables, t-SNE figures of the latent spaces."""
