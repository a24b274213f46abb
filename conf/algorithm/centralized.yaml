# Upper bound: one agent with every training view, same rounds x primal_steps.
name: centralized
