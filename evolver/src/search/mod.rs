pub mod bounded_variation;
pub mod local_competition;
pub mod nsga2;
