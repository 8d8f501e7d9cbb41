// `sqlx::migrate!` embeds migrations/ at compile time: rebuild when a migration is added or
// changed (sqlx's documented advice; stable Rust has no tracked paths for proc macros).
fn main() {
    println!("cargo:rerun-if-changed=../../migrations");
}
