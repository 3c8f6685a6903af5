"""Energy-regularised fine-tuning: L_total = L_task + lambda * L_energy (paper Eqs. 6-7)."""
