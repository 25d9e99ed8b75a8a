"""Agent core of fednpg-ros: policy, rollouts, critic, Fisher-vector products and the local
steps of FedNPG-ADMM and its baselines. Importable without rclpy."""
