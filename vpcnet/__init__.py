"""vpcnet package."""
