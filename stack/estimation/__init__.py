"""omnizen.stack.estimation: pose estimation (EKF fusion, Monte Carlo localisation) and pose feeds."""
