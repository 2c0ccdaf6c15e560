"""Studies on top of the rest: experiments, sweeps, LED-ID training and reports, figures."""
