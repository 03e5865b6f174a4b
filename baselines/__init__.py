"""The paper's reference controller stack (MPC -> DT-CLF -> CBF) and its evaluation; CasADi lives here."""
