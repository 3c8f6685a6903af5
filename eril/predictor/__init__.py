"""The differentiable energy predictor g_phi(s_k, a_k, k) ~ E_act(k) (paper Sec. 3.2)."""
