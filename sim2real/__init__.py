"""sim2real: evaluation of pi_LM, pi_SBPC and pi_SBPC+LM under f_sim vs f_real."""
