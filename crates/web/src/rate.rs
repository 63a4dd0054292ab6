//! `cinedrone rate`: a DQN training run whose reward is live star ratings.
