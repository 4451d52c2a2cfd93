"""The agents: Double DQN (torch reference), the NumPy ensemble of K seeds, and the replay buffer."""
