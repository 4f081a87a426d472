"""Model predictive control: receding-horizon force tracking, and its embedded C step."""
